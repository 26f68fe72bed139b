"""Corner-level joint refinement on the simulated world's corners (calib.sim_corners), with known truth."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from calib import se3
from calib.crossval import cross_validate
from calib.errors import CalibrationError
from calib.observability import analyse_observability
from calib.refine_corners import (
    CornerObservations,
    CornerRefinementError,
    CornerRefinementOptions,
    _camera_model,
    _CornerModel,
    refine_corners,
    still_stretches,
)
from calib.setups import EYE_TO_HAND, solver_streams
from calib.sim_corners import CameraSim, CornerSimulation, simulate_corners
from calib.simulation import World
from calib.streams import PoseStream

PERTURB_X = np.array([0.003, -0.002, 0.004, 0.008, -0.01, 0.006])
PERTURB_Y = np.array([0.006, 0.004, -0.005, 0.006, 0.008, -0.004])
LINE_DELAY_S = 30e-6  # 21.6 ms readout over 720 rows, a typical 720p UVC sensor


def _sim(seed: int, camera: CameraSim, duration_s: float = 8.0, **world: object) -> CornerSimulation:
    return simulate_corners(World.random(np.random.default_rng(seed), **world), np.random.default_rng(seed + 1),
                            camera, duration_s=duration_s, time_offset_s=0.0123)  # fmt: skip


def _start(sim: CornerSimulation) -> tuple[np.ndarray, np.ndarray, float]:
    t = sim.truth
    return t.hand_T_eye @ se3.exp(PERTURB_X), t.base_T_target @ se3.exp(PERTURB_Y), t.time_offset_s + 0.003


def _errors(x: np.ndarray, offset: float, sim: CornerSimulation) -> tuple[float, float, float]:
    t = sim.truth
    return (
        float(se3.rotation_error_rad(x, t.hand_T_eye)),
        float(se3.translation_error(x, t.hand_T_eye)),
        abs(offset - t.time_offset_s),
    )


def test_analytic_jacobian_matches_finite_differences() -> None:
    cam = CameraSim(line_delay_s=LINE_DELAY_S, D=(-0.08, 0.05, 0.001, -0.0005, 0.0))
    sim = _sim(3, cam, duration_s=3.0)
    obs = sim.corners.select_frames(np.arange(0, len(sim.corners), 9))
    k, d5, uv = _camera_model(np.asarray(cam.K), np.asarray(cam.D), obs)
    x, y, offset = _start(sim)
    opts = CornerRefinementOptions(line_delay_s=LINE_DELAY_S, estimate_line_delay=True, estimate_intrinsics=True)
    model = _CornerModel(sim.hand, obs, uv, k, d5, x, y, offset, opts, int(sim.hand.t_ns[0]))
    p = np.zeros(model.n_par)  # the twists at the start: the Jacobian is that of a right perturbation there
    p[12], p[13] = 1e-3, 2e-6  # offset (s), line delay (s/row)
    p[14:] = [2.0, -1.5, 0.7, 0.4]  # fx, fy, cx, cy (px)
    _, jac = model(p, True)
    assert jac is not None
    steps = np.array([1e-6] * 12 + [1e-6, 1e-9] + [1e-3] * 4)
    columns = []
    for h, e in zip(steps, np.eye(len(p)), strict=True):
        columns.append((model(p + h * e, False)[0] - model(p - h * e, False)[0]) / (2 * h))
    numeric = np.stack(columns, axis=-1)
    scale = np.abs(numeric).max(axis=(0, 1)) + 1e-12
    rel = np.abs(jac - numeric).max(axis=(0, 1)) / scale
    # exact for the twists, line delay and intrinsics; the time columns see the kinks of the piecewise-linear
    # hand interpolation at its samples
    assert np.max(rel) < 1e-3


def test_rolling_shutter_modelled_recovers_x_offset_and_line_delay() -> None:
    sim = _sim(5, CameraSim(line_delay_s=LINE_DELAY_S))
    start = _start(sim)
    ignored = refine_corners(sim.hand, sim.corners, sim.camera.K, sim.camera.D, *start)
    modelled = refine_corners(
        sim.hand, sim.corners, sim.camera.K, sim.camera.D, *start,
        CornerRefinementOptions(estimate_line_delay=True),
    )  # fmt: skip
    r = modelled.refinement
    rot, trans, off = _errors(r.hand_T_eye, r.time_offset_s, sim)
    assert rot < np.deg2rad(0.01) and trans < 1e-4 and off < 1e-4
    assert modelled.line_delay_s == pytest.approx(LINE_DELAY_S, rel=0.1)
    assert abs(modelled.line_delay_s - LINE_DELAY_S) < 5 * modelled.sigma_line_delay_s
    assert modelled.noise_px == pytest.approx(sim.camera.noise_px, rel=0.2)
    # the rolling shutter ignored costs many times more (the shear of the readout is taken for pose)
    rot_i, trans_i, _ = _errors(ignored.refinement.hand_T_eye, ignored.refinement.time_offset_s, sim)
    assert trans_i > 5 * trans and rot_i > 3 * rot
    assert ignored.noise_px > 1.2 * modelled.noise_px


def test_global_shutter_errors_within_the_reported_sigmas() -> None:
    sim = _sim(7, CameraSim())
    res = refine_corners(sim.hand, sim.corners, sim.camera.K, sim.camera.D, *_start(sim), eye=sim.eye)
    r = res.refinement
    rot, trans, off = _errors(r.hand_T_eye, r.time_offset_s, sim)
    assert off < 5 * r.spread.sigma_offset_s
    assert rot < 5 * np.linalg.norm(r.spread.sigma_rotation_rad)
    assert trans < 5 * np.linalg.norm(r.spread.sigma_translation_m)
    assert r.converged and res.frames == len(sim.corners) and res.inlier_fraction > 0.97
    # the PnP poses' residuals against the chain are reported beside the pixel ones
    assert 0 < np.median(r.translation_residual_m) < 2e-3
    assert r.parameters[12] == "time_offset_s" and r.spread.covariance.shape == (13, 13)


def test_view_dependent_detection_bias_is_covered_by_the_floor() -> None:
    # a detector that shifts every corner along the board's tilt (as the rendered twin's does, larger here): the
    # fit absorbs it into X, the sandwich cannot see it, the floor of that size covers it
    sim = _sim(7, CameraSim(noise_px=0.05, tilt_bias_px=-0.1))
    got = {}
    for size in (0.0, 0.05, 0.1):
        res = refine_corners(sim.hand, sim.corners, sim.camera.K, sim.camera.D, *_start(sim),
                             CornerRefinementOptions(bias_floor_px=size))  # fmt: skip
        got[size] = res
    _, trans, _ = _errors(got[0.1].refinement.hand_T_eye, got[0.1].refinement.time_offset_s, sim)
    bare = got[0.0].refinement
    assert trans > 3 * np.linalg.norm(bare.spread.sigma_translation_m)  # the sandwich alone is far too small
    assert not np.any(got[0.0].floor_sigma_translation_m) and got[0.0].floor_sigma_offset_s == 0.0
    assert trans < 2 * np.linalg.norm(got[0.1].refinement.spread.sigma_translation_m)
    # the floor is linear in its size, and the reported sigma holds it in quadrature with the sandwich's
    np.testing.assert_allclose(got[0.1].floor_sigma_translation_m, 2 * got[0.05].floor_sigma_translation_m, rtol=1e-6)
    total = got[0.1].refinement.spread.sigma_translation_m
    assert np.all(total >= got[0.1].floor_sigma_translation_m) and np.all(total >= bare.spread.sigma_translation_m)
    assert got[0.1].summary()["bias_floor_px"] == 0.1


def test_solvers_agree() -> None:
    sim = _sim(9, CameraSim(line_delay_s=LINE_DELAY_S), duration_s=3.0)
    opts = CornerRefinementOptions(estimate_line_delay=True)
    gn = refine_corners(sim.hand, sim.corners, sim.camera.K, sim.camera.D, *_start(sim), opts)
    ls = refine_corners(sim.hand, sim.corners, sim.camera.K, sim.camera.D, *_start(sim),
                        dataclasses.replace(opts, solver="least-squares"))  # fmt: skip
    a, b = gn.refinement, ls.refinement
    assert se3.rotation_error_rad(a.hand_T_eye, b.hand_T_eye) < 0.05 * np.linalg.norm(a.spread.sigma_rotation_rad)
    assert se3.translation_error(a.hand_T_eye, b.hand_T_eye) < 0.05 * np.linalg.norm(a.spread.sigma_translation_m)
    assert abs(a.time_offset_s - b.time_offset_s) < 0.05 * a.spread.sigma_offset_s
    assert abs(gn.line_delay_s - ls.line_delay_s) < 0.05 * gn.sigma_line_delay_s


def test_intrinsics_refined_from_a_wrong_start() -> None:
    sim = _sim(11, CameraSim())
    k_wrong = np.asarray(sim.camera.K) + np.array([[6.0, 0, -3.0], [0, 6.0, 2.0], [0, 0, 0]])
    fixed = refine_corners(sim.hand, sim.corners, k_wrong, sim.camera.D, *_start(sim))
    free = refine_corners(sim.hand, sim.corners, k_wrong, sim.camera.D, *_start(sim),
                          CornerRefinementOptions(estimate_intrinsics=True))  # fmt: skip
    truth_k = np.asarray(sim.camera.K)
    got = free.K[[0, 1, 0, 1], [0, 1, 2, 2]] - truth_k[[0, 1, 0, 1], [0, 1, 2, 2]]
    assert np.all(np.abs(got) < np.maximum(5 * free.sigma_intrinsics_px, 0.3))
    err_free = se3.translation_error(free.refinement.hand_T_eye, sim.truth.hand_T_eye)
    err_fixed = se3.translation_error(fixed.refinement.hand_T_eye, sim.truth.hand_T_eye)
    assert err_free < 3e-4 and err_fixed > 10 * err_free  # 6 px of focal length is 3 mm of X here


def test_eye_to_hand_solver_form() -> None:
    sim = _sim(13, CameraSim(line_delay_s=LINE_DELAY_S), setup=EYE_TO_HAND)
    hand_s, _ = solver_streams(sim.hand, sim.eye, EYE_TO_HAND)
    res = refine_corners(hand_s, sim.corners, sim.camera.K, sim.camera.D, *_start(sim),
                         CornerRefinementOptions(estimate_line_delay=True))  # fmt: skip
    rot, trans, off = _errors(res.refinement.hand_T_eye, res.refinement.time_offset_s, sim)
    assert rot < np.deg2rad(0.01) and trans < 2e-4 and off < 2e-4
    assert res.line_delay_s == pytest.approx(LINE_DELAY_S, rel=0.1)


def test_cross_validation_and_observability_take_the_result() -> None:
    sim = _sim(15, CameraSim(), duration_s=10.0)
    res = refine_corners(sim.hand, sim.corners, sim.camera.K, sim.camera.D, *_start(sim), eye=sim.eye)
    r = res.refinement
    cv = cross_validate(sim.hand, sim.eye, r, folds=4)
    assert cv is not None and len(cv.folds) == 4
    assert 0.2 < cv.fold_z_rms["translation"] < 3.0 and 0.2 < cv.fold_z_rms["time_offset"] < 3.0
    obs = analyse_observability(r.spread.information, r.hand_T_eye, estimate_offset=True)
    assert not obs.problems()


def test_still_stretches_are_the_frames_of_a_hand_at_rest() -> None:
    # the hand at rest for 1 s, then 0.1 m/s along x for 1 s, turning 20 deg/s about z for 1 s, at rest for 1 s
    t = np.arange(0.0, 4.0, 1 / 500)
    pos = np.zeros((len(t), 3))
    pos[:, 0] = 0.1 * np.clip(t - 1.0, 0.0, 1.0)
    angle = np.deg2rad(20.0) * np.clip(t - 2.0, 0.0, 1.0)
    rot = np.stack([np.cos(angle), -np.sin(angle), np.zeros_like(t), np.sin(angle), np.cos(angle),
                    np.zeros_like(t), np.zeros_like(t), np.zeros_like(t), np.ones_like(t)], axis=1)  # fmt: skip
    poses = se3.make_poses(rot.reshape(-1, 3, 3), pos)
    frames = np.arange(0.05, 3.96, 1 / 30)
    label = still_stretches(t, poses, frames, 0.02)
    first, last = frames < 1.0 - 0.02, frames > 3.0 + 0.02
    assert len(set(label[first])) == 1 and len(set(label[last])) == 1 and label[first][0] != label[last][0]
    moving = ~first & ~last
    assert len(set(label[moving])) == moving.sum()  # each frame of the motion (translation, then turn) its own view
    assert list(label) == sorted(label) and label[0] == 0
    # a hand creeping 1 mm/s is never one view for long: stretches of at most 20 um
    creep = se3.make_poses(np.tile(np.eye(3), (len(t), 1, 1)), np.outer(1e-3 * t, [1.0, 0.0, 0.0]))
    sizes = np.bincount(still_stretches(t, creep, frames, 0.002))
    assert sizes.max() <= 1 + int(2e-5 / 1e-3 * 30)


def test_a_still_stretch_counts_once() -> None:
    # the hand held still for the first 2 s: those 60 frames are one image (a twin renders no sensor noise), whose
    # error (here a shift of its corners, 0.2 / -0.15 px) they share. Counted per frame it outweighs the motion's
    # views: X 4x worse; counted once, X as good as without the rest, and the stretch is one view
    sim = _sim(7, CameraSim(noise_px=0.05))
    c, m = sim.corners, 60
    th = sim.hand.t_s(int(sim.hand.t_ns[0]))
    t_m = (c.t_ns[m] - sim.hand.t_ns[0]) / 1e9 + sim.truth.time_offset_s
    poses = sim.hand.poses.copy()
    poses[th <= t_m] = se3.interpolate_poses(th, sim.hand.poses, [t_m])[0]
    hand = PoseStream(sim.hand.t_ns, poses, "hand")
    view = c.frame == m
    shared = (c.image_points[view] + np.array([0.2, -0.15]), c.object_points[view])
    views = [shared if k <= m else (c.image_points[c.frame == k], c.object_points[c.frame == k]) for k in range(len(c))]
    corners = CornerObservations.from_views(c.t_ns, [v[0] for v in views], [v[1] for v in views], c.image_size)
    got = {}
    for once in (True, False):
        options = CornerRefinementOptions(still_once=once)
        got[once] = refine_corners(hand, corners, sim.camera.K, sim.camera.D, *_start(sim), options)
    moving = refine_corners(sim.hand, c, sim.camera.K, sim.camera.D, *_start(sim))
    # frames 0..m-1 one view; frame m's capture reaches into the motion
    assert got[True].still is not None and got[True].still.merged == m - 1
    views = len(c) - (m - 1)
    assert got[True].frames == views and got[True].summary()["still"] == {"frames": len(c), "views": views}
    assert got[False].still is not None and got[False].still.merged == 0 and got[False].frames == len(c)
    err = {k: _errors(v.refinement.hand_T_eye, v.refinement.time_offset_s, sim) for k, v in got.items()}
    base = _errors(moving.refinement.hand_T_eye, moving.refinement.time_offset_s, sim)
    assert err[False][1] > 3 * err[True][1] and err[False][0] > 3 * err[True][0]
    assert err[True][1] < 1.5 * base[1] and err[True][0] < 1.5 * base[0]
    assert err[True][1] < 3 * np.linalg.norm(got[True].refinement.spread.sigma_translation_m)


def test_bad_input_is_one_clear_error() -> None:
    with pytest.raises(CornerRefinementError, match="line delay"):
        CornerRefinementOptions(line_delay_s=-1e-6)
    with pytest.raises(CornerRefinementError, match="disagree"):
        CornerObservations(np.array([0, 1]), np.array([0, 1]), np.zeros((3, 2)), np.zeros((2, 3)), (640, 480))
    with pytest.raises(CornerRefinementError, match="solver"):
        CornerRefinementOptions(solver="magic")
    with pytest.raises(CornerRefinementError, match="bias_floor_px"):
        CornerRefinementOptions(bias_floor_px=float("nan"))
    sim = _sim(17, CameraSim(), duration_s=2.0)
    few = sim.corners.select_frames(np.arange(5))
    with pytest.raises(CalibrationError, match="need 10"):
        refine_corners(sim.hand, few, sim.camera.K, sim.camera.D, *_start(sim))
    # a hand at rest the whole time: its 60 frames are one view
    still = PoseStream(sim.hand.t_ns, np.repeat(sim.hand.poses[:1], len(sim.hand), axis=0), "hand")
    with pytest.raises(CalibrationError, match="only 1 distinct views among 60 frames"):
        refine_corners(still, sim.corners, sim.camera.K, sim.camera.D, *_start(sim))
