"""Screw invariants of relative motions (CHESS step 1): ground truth, invariance, rate normalisation, gaps."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from calib import se3
from calib.errors import InsufficientMotionError
from calib.screw import relative_screw, screw_invariants, step_for_span
from calib.simulation import DEFAULT_EPOCH_NS, World
from calib.streams import PoseStream
from tests.calib.strategies import pose_batches, poses, twists, worlds


def constant_twist_stream(twist: np.ndarray, t0_pose: np.ndarray, rate_hz: float, jitter: np.ndarray) -> PoseStream:
    """T(t) = T0 @ exp(t (v, omega)): a constant screw motion, |omega| and v . omega/|omega| known exactly.

    ``jitter`` (n,) in periods: sample k is taken at ``2 s + (k + jitter[k]) / rate_hz``."""
    t = 2.0 + (np.arange(len(jitter)) + jitter) / rate_hz
    poses = t0_pose @ se3.exp(t[:, None] * twist[None, :])
    return PoseStream.from_seconds(t, poses, name="twist")


@st.composite
def relative_motions(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray]:
    """Pose pairs (a, b) (N, 4, 4) whose relative motions span the three regimes of :func:`relative_screw`: 8
    rotations by 1e-8 to 1e-7 * pi rad (the axial vector is mostly round-off; below ~1e-9 rad the axis, hence d,
    is not defined at all), 8 within 1e-3 rad of pi (the general routine takes over) down to 1e-4 from it, and 16
    from 1e-3 rad up to pi."""
    tiny = draw(pose_batches(8, min_angle=1e-8, max_angle=1e-7 * np.pi))
    near_pi = draw(pose_batches(8, min_angle=np.pi - 1e-3, max_angle=np.pi - 1e-4))
    general = draw(pose_batches(16, min_angle=1e-3, max_angle=np.pi))
    a = draw(pose_batches(32, max_angle=np.pi))
    return a, a @ np.concatenate([tiny, near_pi, general])


@settings(max_examples=25, deadline=None)
@given(relative_motions())
def test_relative_screw_matches_general_routine(pairs: tuple[np.ndarray, np.ndarray]) -> None:
    a, b = pairs
    theta, d = relative_screw(a, b)
    theta_ref, d_ref, _ = se3.screw_parameters(se3.relative(a, b))
    np.testing.assert_allclose(theta, theta_ref, atol=1e-12)
    # A rotation by pi is the same about l and -l, so there d = t . l has no sign: each routine takes the axis its
    # quaternion gives (w within round-off of 0). Hypothesis draws exactly pi from the general batch's bound.
    at_pi = np.pi - theta_ref < 1e-12
    np.testing.assert_allclose(np.where(at_pi, np.abs(d), d)[8:], np.where(at_pi, np.abs(d_ref), d_ref)[8:], atol=1e-9)
    np.testing.assert_allclose(d[:8], d_ref[:8], atol=1e-6)  # axis of a 1e-7 rad rotation: ill-conditioned


@settings(max_examples=25, deadline=None)
@given(world=worlds(), frames=pose_batches(2, max_angle=np.pi), span=st.sampled_from([None, 0.05, 0.2]))
def test_invariants_equal_under_conjugation_and_hand_eye_change(
    world: World, frames: np.ndarray, span: float | None
) -> None:
    t = 5.0 + np.arange(200) / 100.0
    base_T_hand = world.base_T_hand(t)
    y, x = frames
    hand = PoseStream.from_seconds(t, base_T_hand)
    conj = PoseStream.from_seconds(t, y @ base_T_hand @ se3.inv(y))
    # target_T_eye = inv(base_T_target) @ base_T_hand @ X for any rig X: relative motions are conjugated by X.
    eye = PoseStream.from_seconds(t, se3.inv(y) @ base_T_hand @ x)
    origin = int(hand.t_ns[0])
    ref = screw_invariants(hand, origin, span)
    for other in (conj, eye):
        sig = screw_invariants(other, origin, span)
        np.testing.assert_allclose(sig.theta_rate, ref.theta_rate, atol=1e-9)
        np.testing.assert_allclose(sig.d_rate, ref.d_rate, atol=1e-7)
        np.testing.assert_allclose(sig.klein_rate, ref.klein_rate, atol=1e-7)


@settings(max_examples=20, deadline=None)
@given(rate_a=st.floats(50.0, 1000.0), rate_b=st.floats(50.0, 1000.0), world=worlds())
def test_theta_rate_does_not_depend_on_the_sampling_rate(rate_a: float, rate_b: float, world: World) -> None:
    sigs = []
    for rate in (rate_a, rate_b):
        t = 5.0 + np.arange(0.0, 4.0, 1.0 / rate)
        stream = PoseStream.from_seconds(t, world.target_T_eye(t))
        sigs.append(screw_invariants(stream, int(stream.t_ns[0]), None))
    a, b = sigs
    query = np.linspace(0.1, 3.9, 200)
    # Consecutive-sample chords of a smooth motion: |omega| up to O(dt^2), whatever the rate.
    np.testing.assert_allclose(
        np.interp(query, a.t_s, a.theta_rate), np.interp(query, b.t_s, b.theta_rate), rtol=0, atol=2e-3
    )
    assert a.theta_rate.max() > 0.1  # the world does rotate


@pytest.mark.parametrize("span", [None, 0.1])
@settings(max_examples=20, deadline=None)
@given(
    twist=twists(max_angular_speed=1.0, max_linear_speed=0.1, min_angular_speed=0.05),
    t0_pose=poses(max_angle=np.pi),
    jitter=hnp.arrays(np.float64, 300, elements=st.floats(-0.12, 0.12)),
)
def test_constant_twist_gives_exact_rates_despite_jitter(
    twist: np.ndarray, t0_pose: np.ndarray, jitter: np.ndarray, span: float | None
) -> None:
    """60 Hz with up to 2 ms of jitter; |omega| of at least 0.05 rad/s so that the axis of each step (0.05 / 60
    rad and more) is well above round-off, at most 1 rad/s so that a 0.1 s span stays far below pi."""
    v, omega = twist[:3], twist[3:]
    stream = constant_twist_stream(twist, t0_pose, 60.0, jitter)
    sig = screw_invariants(stream, int(stream.t_ns[0]), span)
    speed = np.linalg.norm(omega)
    np.testing.assert_allclose(sig.theta_rate, speed, rtol=1e-6)
    np.testing.assert_allclose(sig.d_rate, v @ omega / speed, rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(sig.klein_rate, v @ omega, rtol=1e-5, atol=1e-9)
    assert sig.step == step_for_span(stream.rate_hz, span)
    assert sig.valid.all()


def test_step_span_and_midpoint_times_at_epoch_scale() -> None:
    rate = 30.0
    t_ns = DEFAULT_EPOCH_NS + np.rint(np.arange(100) * 1e9 / rate).astype(np.int64)
    poses = World().target_T_eye(np.arange(100) / rate)
    stream = PoseStream(t_ns, poses)
    origin = DEFAULT_EPOCH_NS - 1_000_000_000
    sig = screw_invariants(stream, origin, span_s=0.2)
    assert sig.step == 6
    assert len(sig) == 94
    expected_mid = 1.0 + (np.arange(94) + 3) / rate
    np.testing.assert_allclose(sig.t_s, expected_mid, atol=2e-9)
    np.testing.assert_allclose(sig.span_s, 6 / rate, atol=2e-9)
    assert sig.nominal_span_s == pytest.approx(0.2)


def test_gap_invalidates_exactly_the_motions_across_it() -> None:
    rate = 50.0
    t = np.arange(200) / rate
    keep = ~((t > 1.0) & (t < 1.7))  # a 0.7 s hole
    stream = PoseStream.from_seconds(t[keep], World().target_T_eye(t[keep]))
    k = 3
    sig = screw_invariants(stream, int(stream.t_ns[0]), span_s=k / rate)
    tk = t[keep]
    gap_after = int(np.flatnonzero(np.diff(tk) > 0.1)[0])  # index of the last sample before the hole
    i = np.arange(len(sig))
    expected_valid = ~((i <= gap_after) & (i + k > gap_after))
    np.testing.assert_array_equal(sig.valid, expected_valid)
    assert np.count_nonzero(~sig.valid) == k
    # A single dropped frame (2 periods) is not a gap; its rate stays right thanks to the actual span.
    drop = np.ones(200, dtype=bool)
    drop[50] = False
    dropped = PoseStream.from_seconds(t[drop], World().target_T_eye(t[drop]))
    sig_d = screw_invariants(dropped, int(dropped.t_ns[0]), None)
    full = screw_invariants(PoseStream.from_seconds(t, World().target_T_eye(t)), int(dropped.t_ns[0]), None)
    assert sig_d.valid.all()
    np.testing.assert_allclose(sig_d.theta_rate[49], np.interp(sig_d.t_s[49], full.t_s, full.theta_rate), rtol=1e-3)


def test_refuses_too_short_streams_and_bad_spans() -> None:
    t = np.arange(5) / 30.0
    stream = PoseStream.from_seconds(t, World().target_T_eye(t), name="short")
    with pytest.raises(InsufficientMotionError, match="5 samples"):
        screw_invariants(stream, 0, span_s=1.0)
    with pytest.raises(ValueError, match="span_s"):
        screw_invariants(stream, 0, span_s=-0.1)
    with pytest.raises(ValueError, match="translation"):
        screw_invariants(stream, 0).translation_rate("pitch")
