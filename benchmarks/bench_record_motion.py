"""What a recorded motion gives: simulated recordings calibrated against their ground truth, and a planned motion's
achieved one-sigmas against its predicted ones.

    station record --config sim --motion auto --duration 30 --yes --out auto.mcap   # the planned motion
    station record --config sim --duration 30 --out orbit.mcap                      # the scripted orbit
    python benchmarks/bench_record_motion.py auto.mcap orbit.mcap

Per recording: which motion ran (the ``station.motion`` metadata), the X error (deg, mm) and the offset error (ms)
against the truth, the share of frames with the board detected, the one-sigmas along X's principal directions
(largest first, the planner's order) and, for a planned motion, achieved over predicted; and the recorded hand
motion's peaks against the configuration's ``[motion]`` limits (differences of the hand stream at 25 Hz: the
limits are the planner's, on a smooth trajectory; the twin's servo catching up after a late tick shows as
short spikes at the stream's own rate). And the detected frames at rest before and after the motion: on the
twin, which renders no sensor noise, each still stretch is one image with one error (docs/motion.md, "The noise
defaults (measured)").

``--offline DIR``: the configuration's simulated station rendered offline into ``DIR/plan.mcap`` (its
``--motion auto`` plan) and ``DIR/orbit.mcap`` (the scripted orbit), 30 s each, then evaluated as above. The hand
stream is the motion itself at 500 Hz; the frames are rendered at 30 fps by the camera twin's own renderer
(``SyntheticCameraDriver.render_frame``: its exposure, shutter, line delay and stamps) without its real-time clock,
so every frame is there whatever the machine's load (the live twin renders a frame of the plan in about 20 ms of
CPU at 1280x720 with an 8 ms rolling-shutter exposure, ``benchmarks/bench_render.py``, and on a shared 2-core machine
delivers a fifth of them or less: the station's other processes take most of the CPU). What
this leaves out of a live recording: the servo's tracking and the stamps' wander under load.

    python benchmarks/bench_record_motion.py --offline /tmp/offline            # station/configs/sim.toml
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.support import machine_line  # noqa: E402


def _principal(cov: np.ndarray) -> np.ndarray:
    return np.sqrt(np.clip(np.sort(np.linalg.eigvalsh(cov))[::-1], 0.0, None))


def evaluate(path: Path, config_name: str) -> dict[str, Any]:
    from calib import se3
    from station.calibration.calibrate import calibrate_recording
    from station.config import load_config
    from station.errors import MotionError
    from station.motion.execute import check_plan
    from station.motion.request import execute_limits
    from station.recording.reader import open_recording
    from station.recording.truth import recorded_truth

    rec = open_recording(path)
    truth = recorded_truth(rec)
    if truth is None:
        raise SystemExit(f"{path}: not a simulated recording (no ground truth)")
    out: dict[str, Any] = {"motion": (rec.metadata_json("station") or {}).get("motion")}
    result = calibrate_recording(path, processes=1)
    cal = result.calibration
    x, xt = np.asarray(cal.hand_T_eye), np.asarray(truth.hand_T_eye)
    out["rot_err_deg"] = float(np.degrees(se3.rotation_error_rad(x[None], xt[None])[0]))
    out["trans_err_mm"] = float(1e3 * np.linalg.norm(x[:3, 3] - xt[:3, 3]))
    out["offset_err_ms"] = float(1e3 * (cal.time_offset_s - truth.time_offset_s))
    det = result.detections
    assert rec.hand_topic is not None
    hand_ns = rec.read_pose_stream(rec.hand_topic).t_ns
    span_s = max(float(hand_ns[-1] - hand_ns[0]) / 1e9, 1e-9)
    out["detected"] = (
        f"{len(det)} of {det.frames_total} frames ({100.0 * len(det) / max(det.frames_total, 1):.1f} %; "
        f"{det.frames_total / span_s:.1f} frames/s recorded over the hand stream's {span_s:.1f} s)"
    )
    u = cal.uncertainty
    if u is not None and u.covariance is not None:
        c = np.asarray(u.covariance)
        out["sigma_rot_deg"] = np.degrees(_principal(c[:3, :3]))
        out["sigma_trans_mm"] = 1e3 * _principal(c[3:6, 3:6])
        out["sigma_offset_ms"] = 1e3 * float(u.time_offset_s)
    if result.corner_refinement is not None:
        out |= _corner_level(rec, result, truth)
    predicted = (out["motion"] or {}).get("predicted") or {}
    if predicted and "sigma_rot_deg" in out:
        out["ratio_trans"] = out["sigma_trans_mm"] / np.asarray(predicted["translation_mm"])
        out["ratio_rot"] = out["sigma_rot_deg"] / np.asarray(predicted["rotation_deg"])
        if predicted.get("offset_ms"):
            out["ratio_offset"] = out["sigma_offset_ms"] / float(predicted["offset_ms"])
    assert rec.hand_topic is not None
    hand = rec.read_pose_stream(rec.hand_topic)
    out["at_rest"] = _frames_at_rest(hand.t_ns, hand.poses, np.asarray(det.t_ns))
    t = (hand.t_ns - hand.t_ns[0]) / 1e9
    step = max(1, int(round((len(t) - 1) / max(t[-1], 1e-9) / 25.0)))
    keep = np.concatenate([[True], np.diff(t) > 0])
    try:
        check_plan(t[keep][::step], hand.poses[keep][::step], execute_limits(load_config(config_name), hand.poses[0]))
        out["limits"] = "kept"
    except MotionError as exc:
        out["limits"] = str(exc).replace("the plan", "the recorded motion")
    return out


#: the hand within this of its first or its last position is at rest (before or after the motion)
REST_M = 5e-5


def _frames_at_rest(hand_t_ns: np.ndarray, hand_poses: np.ndarray, frame_t_ns: np.ndarray) -> tuple[int, int, int]:
    """Detected frames before the hand leaves its first position and after it reaches its last (within
    :data:`REST_M`), and all: ``(before, after, frames)``. The twin renders no sensor noise, so the frames of a still
    board are one image with one error, persisting over the rest (docs/motion.md, "The noise defaults")."""
    p = hand_poses[:, :3, 3]
    moving = np.flatnonzero((np.linalg.norm(p - p[0], axis=1) > REST_M) & (np.linalg.norm(p - p[-1], axis=1) > REST_M))
    if len(moving) == 0:
        return len(frame_t_ns), 0, len(frame_t_ns)
    start, end = hand_t_ns[moving[0]], hand_t_ns[moving[-1]]
    return int(np.sum(frame_t_ns < start)), int(np.sum(frame_t_ns > end)), len(frame_t_ns)


def _corner_level(rec: Any, result: Any, truth: Any) -> dict[str, Any]:
    """The corner-level fit's noise, white-noise and floor sigmas, persisting errors and the model's prediction."""
    from calib.motion.executed import information_noise_px

    fit = result.corner_refinement
    ref = fit.refinement
    out: dict[str, Any] = {
        "noise_px": fit.noise_px,
        "white_trans_mm": 1e3 * np.asarray(ref.spread.white_sigma_translation_m),
        "white_rot_deg": np.degrees(ref.spread.white_sigma_rotation_rad),
        "white_offset_ms": 1e3 * ref.spread.white_sigma_offset_s,
        "floor_trans_mm": 1e3 * np.asarray(fit.floor_sigma_translation_m),
        "floor_rot_deg": np.degrees(fit.floor_sigma_rotation_rad),
        "effective": f"{ref.spread.effective_samples:.0f} of {fit.frames} frames",
        "rms_px": fit.rms_px / np.sqrt(2.0),
        "information_px": information_noise_px(fit),
        "persisting": _persisting(ref, fit.noise_px),
        "scatter": _reported_scatter(ref),
    }
    out["executed"] = _executed_prediction(rec, result, truth, out["information_px"], out["persisting"])
    return out


#: white-residual draws of :func:`_reported_scatter`
SCATTER_DRAWS = 50


def _reported_scatter(ref: Any, draws: int = SCATTER_DRAWS) -> dict[str, tuple[float, float, float]]:
    """How far the reported (sandwich) sigma scatters around the white one when the model is exact: white residuals
    drawn on the fit's own scaled Jacobian (its zero padding kept), the reported covariance's rule applied
    (:func:`calib.uncertainty.sandwich_covariance`: the larger of the HAC and the block sandwich per parameter);
    the median, 84th and 95th percentile of reported over white, for X's six parameters pooled and the offset."""
    from calib.refine_corners import HUBER_SIGMAS
    from calib.uncertainty import sandwich_covariance

    sj = np.asarray(ref.spread.scaled_jacobian)
    padding = ~np.any(sj != 0, axis=2)
    rng = np.random.default_rng(0)
    ratios = []
    for _ in range(draws):
        r = np.where(padding, 0.0, rng.standard_normal(padding.shape))
        est = sandwich_covariance(sj, r, HUBER_SIGMAS)
        ratios.append(np.sqrt(np.diag(est.covariance)[:13] / np.diag(est.white_covariance)[:13]))
    a = np.array(ratios)

    def band(x: np.ndarray) -> tuple[float, float, float]:
        q = np.percentile(x, [50, 84, 95])
        return float(q[0]), float(q[1]), float(q[2])

    return {"X": band(a[:, :6].ravel()), "offset": band(a[:, 12])}


#: the lags (s) over which :func:`_persisting` averages the residuals' autocovariance: past the white noise (the
#: neighbouring frames), within the prediction's correlation time (``CornerNoise.corr_s``)
PERSISTING_LAGS_S = (0.2, 2.0)


def _persisting(ref: Any, noise_px: float) -> dict[str, float]:
    """The errors that persist over seconds in a corner-level fit, as the prediction's ``CornerNoise`` has them:
    each frame's best time shift (ms) and the shift common to its corners once that is removed (px, u and v),
    their rms from the autocovariance at lags within :data:`PERSISTING_LAGS_S` (white noise has none there)."""
    sj, sr = ref.spread.scaled_jacobian, ref.spread.scaled_residuals
    t = np.asarray(ref.residual_t_s, dtype=np.float64)
    jo = sj[:, :, 12]
    den = np.einsum("ka,ka->k", jo, jo)
    num = np.einsum("ka,ka->k", jo, sr)
    dt = num / np.maximum(den, 1e-30)
    rest = (sr - jo * dt[:, None]).reshape(len(sr), -1, 2) * noise_px
    valid = np.any(sj != 0, axis=2).reshape(len(sr), -1, 2)[..., 0]
    shift = np.array([r[v].mean(axis=0) if v.any() else np.zeros(2) for r, v in zip(rest, valid, strict=True)])
    lag = np.abs(np.subtract.outer(t, t))
    band = (lag > PERSISTING_LAGS_S[0]) & (lag <= PERSISTING_LAGS_S[1])
    moving = den > np.percentile(den, 20)  # a still frame says nothing of its time

    def rms(x: np.ndarray, w: np.ndarray) -> float:
        x = x - np.average(x, weights=w)
        ww = np.outer(w, w) * band
        return float(np.sqrt(max(0.0, float(np.sum(np.outer(x, x) * ww) / max(np.sum(ww), 1e-300)))))

    return {
        "timing_ms": 1e3 * rms(np.where(moving, dt, 0.0), np.where(moving, den, 0.0)),
        "shift_u_px": rms(shift[:, 0], np.ones(len(t))),
        "shift_v_px": rms(shift[:, 1], np.ones(len(t))),
    }


def _executed_prediction(
    rec: Any, result: Any, truth: Any, noise_px: float, persisting: dict[str, float]
) -> dict[str, Any]:
    """The planner's model on what was executed (:func:`calib.motion.executed.executed_information`): the recorded
    hand poses at the detected frames' instants, each frame counting the corners detected in it, the true X and
    target pose, the recording's camera and board, the corner noise the calibration's information divides by
    (``noise_px``), the persisting errors at their defaults and as measured here. Against the plan's prediction it
    shows what the execution changed (frames lost, the motion tracked); against the achieved sigma what the model
    leaves out."""
    from calib.motion.executed import board_points, executed_information
    from calib.motion.information import covariance_with_floor
    from calib.motion.limits import CornerNoise, PlanningProblem

    hand = rec.read_pose_stream(rec.hand_topic)
    th = (hand.t_ns - hand.t_ns[0]) / 1e9
    det = result.detections
    tf = (det.t_ns - hand.t_ns[0]) / 1e9 + float(result.calibration.time_offset_s)
    detected = np.array([len(p) for p in det.image_points])
    share = _view_share(hand, tf, result.corner_refinement, result.intrinsics.image_size[1])
    intr = result.intrinsics
    width, height = intr.image_size
    problem = PlanningProblem(
        np.asarray(truth.hand_T_eye), np.asarray(truth.base_T_target), hand.poses[0], np.asarray(intr.K), width,
        height, board_points(det.object_points), np.zeros(3), corners=CornerNoise(pixel_px=noise_px),
    )  # fmt: skip
    model = executed_information(problem, th, hand.poses, tf, detected, share)
    # and with the persisting errors as measured in this recording (_persisting) instead of the defaults
    measured = CornerNoise(pixel_px=noise_px, shift_px=(persisting["shift_u_px"], persisting["shift_v_px"]),
                           timing_s=1e-3 * persisting["timing_ms"])  # fmt: skip
    middle_measured = executed_information(replace(problem, corners=measured), th, hand.poses, tf, detected,
                                           share).middle  # fmt: skip
    out: dict[str, Any] = {"frames": len(model.t_s)}
    variants = (("white", None, None), ("floor", model.bias, None), ("full", model.bias, model.middle),
                ("measured", model.bias, middle_measured))  # fmt: skip
    for name, b, m in variants:
        c = covariance_with_floor(model.information, b, m)
        out[name] = (1e3 * _principal(c[0:3, 0:3]), np.degrees(_principal(c[3:6, 3:6])), 1e3 * np.sqrt(c[12, 12]))
    return out


def _view_share(hand: Any, frame_t_s: np.ndarray, fit: Any, height_px: int) -> np.ndarray | None:
    """Each frame's share of a view as the corner-level fit counted it: ``1 / n`` in a still stretch of n frames
    (:func:`calib.refine_corners.still_stretches`, with the fit's line delay), 1 elsewhere; None when the fit
    counted every frame."""
    from calib.refine_corners import capture_spread_s, still_stretches

    if fit.still is None or fit.still.merged == 0:
        return None
    spread = capture_spread_s(fit.line_delay_s, height_px)
    label = still_stretches((hand.t_ns - hand.t_ns[0]) / 1e9, hand.poses, frame_t_s, spread)
    return np.asarray(1.0 / np.bincount(label)[label], dtype=np.float64)


def render_offline(config_name: str, out_dir: Path, duration_s: float = 30.0) -> list[Path]:
    """``out_dir/plan.mcap`` and ``out_dir/orbit.mcap``: the station of ``config_name`` rendered offline along its
    ``--motion auto`` plan and along the scripted orbit (module docstring)."""
    from calib import se3
    from calib.setups import frames
    from drivers.sim.synthetic_camera import SyntheticCameraDriver
    from station.config import load_config
    from station.motion.request import auto_request
    from station.recording.camera import camera_record
    from station.recording.topics import (
        CAMERA_CALIBRATION,
        CAMERA_IMAGE,
        META_CAMERA,
        META_GROUND_TRUTH,
        META_STATION,
        META_TARGET,
        ROBOT_POSE,
    )
    from station.recording.writer import RecordingWriter
    from station.sim.world import build_world, eye_camera_truth

    config = load_config(config_name)
    assert config.sim is not None, "--offline needs a simulated station"
    epoch_ns = 1_700_000_000 * 1_000_000_000
    world = build_world(config, epoch_ns)
    request = auto_request(config, duration_s)
    plan = request.plan
    e_h, e_e = config.sim.hand.latency_s, config.sim.eye.stamp_error_s
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, flange in (
        ("plan", lambda t: plan.pose_at(np.clip(t, 0.0, plan.duration_s))),
        ("orbit", world.base_T_flange),
    ):
        motion = None
        if name == "plan":
            motion = {"plan_id": plan.plan_id, "kind": plan.kind, "source": request.source, "mode": "offline",
                      "predicted": request.predicted}  # fmt: skip

        def eye_at(t_ns: np.ndarray, flange: Any = flange) -> np.ndarray:
            return np.asarray(se3.inv(flange((np.asarray(t_ns) - epoch_ns) / 1e9 - e_e) @ world.X) @ world.target_pose)

        options = {k: v for k, v in config.device("eye").options.items() if k != "render_process"}
        cam = SyntheticCameraDriver(pose_at=eye_at, **options)
        renderer = cam._params.build()
        t_hand = epoch_ns + np.round(np.arange(-1.0, duration_s + 1.0, 1 / 500) * 1e9).astype(np.int64)
        t_cam = epoch_ns + np.round(np.arange(0.2, duration_s - 0.2, 1 / cam.fps) * 1e9).astype(np.int64)
        pos, quat = se3.pos_quat_from_matrix(flange((t_hand - epoch_ns) / 1e9 - e_h))  # stamped e_h late
        names = frames(world.setup)
        truth = {names.x_name: world.X.tolist(), names.y_name: world.target_pose.tolist(), "setup": world.setup,
                 "time_offset_s": e_h - e_e, "eye_camera": eye_camera_truth(config)}  # fmt: skip
        path = out_dir / f"{name}.mcap"
        writer = RecordingWriter(path, force=True, chunk_size=256 * 1024)
        writer.write_metadata(META_TARGET, config.target.as_metadata())
        station: dict[str, Any] = {"name": "offline", "hand_topic": ROBOT_POSE, "eye_topic": CAMERA_IMAGE,
                                   "simulated": True}  # fmt: skip
        if motion is not None:
            station["motion"] = motion
        writer.write_metadata(META_STATION, station)
        writer.write_metadata(META_GROUND_TRUTH, truth)
        record = camera_record([cam.describe()])
        assert record is not None
        writer.write_metadata(META_CAMERA, record)
        events = sorted([(int(t), 0, k) for k, t in enumerate(t_hand)] + [(int(t), 1, k) for k, t in enumerate(t_cam)])
        for stamp, kind, k in events:
            if kind == 0:
                writer.write_pose(ROBOT_POSE, stamp + 1_000_000, stamp, k, "base", pos[k], quat[k])
                continue
            if k == 0:
                writer.write_calibration(CAMERA_CALIBRATION, stamp, stamp, "camera", cam.K, [0.0] * 5, cam.width,
                                         cam.height)  # fmt: skip
            jpeg = cam.render_frame(renderer, stamp)
            writer.write_image(CAMERA_IMAGE, stamp + 45_000_000, stamp, k, "camera", "jpeg", jpeg)
        writer.finish()
        paths.append(path)
    return paths


def _vec(v: Any, digits: int = 4) -> str:
    return "[" + " ".join(f"{x:.{digits}f}" for x in v) + "]"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recordings", type=Path, nargs="*")
    ap.add_argument("--config", default="sim", help="the configuration whose [motion] limits apply (default sim)")
    ap.add_argument("--offline", type=Path, metavar="DIR", help="render the station's plan and orbit offline into DIR")
    args = ap.parse_args()
    from calib.motion.limits import SHIFT_PX, TIMING_S

    print(machine_line())
    recordings = list(args.recordings)
    if args.offline is not None:
        recordings += render_offline(args.config, args.offline)
    if not recordings:
        ap.error("give recordings or --offline DIR")
    for path in recordings:
        r = evaluate(path, args.config)
        m = r["motion"]
        what = "scripted orbit" if not m else f"plan {m['plan_id']} ({m['kind']}, {m['source']}, {m['mode']})"
        print(f"{path.name}: {what}")
        print(f"  X error {r['rot_err_deg']:.4f} deg / {r['trans_err_mm']:.3f} mm, offset error "
              f"{r['offset_err_ms']:+.3f} ms; board detected in {r['detected']}")  # fmt: skip
        before, after, frames = r["at_rest"]
        print(f"  detected frames at rest (the hand within {1e3 * REST_M:g} mm of its first / last position): "
              f"{before} before the motion, {after} after it, of {frames}")  # fmt: skip
        if "sigma_rot_deg" in r:
            print(f"  one-sigma X rot {_vec(r['sigma_rot_deg'])} deg, trans {_vec(r['sigma_trans_mm'])} mm, "
                  f"offset {r['sigma_offset_ms']:.4f} ms")  # fmt: skip
        if "noise_px" in r:
            print(f"  corner level: noise {r['noise_px']:.3f} px (MAD), {r['rms_px']:.3f} px (rms), "
                  f"{r['information_px']:.4f} px (its information's), effective samples "
                  f"{r['effective']}; white-noise sigmas (hand axes) rot {_vec(r['white_rot_deg'])} deg, trans "
                  f"{_vec(r['white_trans_mm'])} mm, offset {r['white_offset_ms']:.4f} ms; detection-bias floor rot "
                  f"{_vec(r['floor_rot_deg'])} deg, trans {_vec(r['floor_trans_mm'])} mm")  # fmt: skip
            q = r["persisting"]
            print(f"  persisting over {PERSISTING_LAGS_S[0]:g}-{PERSISTING_LAGS_S[1]:g} s (the prediction's defaults: "
                  f"{1e3 * TIMING_S:.3f} ms, {SHIFT_PX[0]:.4f} / {SHIFT_PX[1]:.4f} px): frame time "
                  f"{q['timing_ms']:.4f} ms rms, common corner shift u {q['shift_u_px']:.4f} px, v "
                  f"{q['shift_v_px']:.4f} px")  # fmt: skip
            sx, so = r["scatter"]["X"], r["scatter"]["offset"]
            print(f"  the reported sigma's own scatter (white residuals on this fit's Jacobian, {SCATTER_DRAWS} draws; "
                  f"median / 84 % / 95 % of reported over white): X {sx[0]:.2f} / {sx[1]:.2f} / {sx[2]:.2f}, offset "
                  f"{so[0]:.2f} / {so[1]:.2f} / {so[2]:.2f}")  # fmt: skip
            e = r["executed"]
            parts = (("white", "white noise"), ("floor", "+ floor"), ("full", "+ floor + persisting errors"),
                     ("measured", "+ floor + the persisting errors measured here"))  # fmt: skip
            for name, label in parts:
                t, rot, off = e[name]
                print(f"  the planner's model on the executed motion ({e['frames']} frames, {label}): rot "
                      f"{_vec(rot)} deg, trans {_vec(t)} mm, offset {off:.4f} ms")  # fmt: skip
            t, rot, off = e["full"]
            print(f"  achieved / model on the executed motion: trans {_vec(r['sigma_trans_mm'] / t, 2)}, rot "
                  f"{_vec(r['sigma_rot_deg'] / rot, 2)}, offset {r['sigma_offset_ms'] / off:.2f}")  # fmt: skip
            t, rot, off = e["measured"]
            print(f"  achieved / model with the measured persisting errors: trans {_vec(r['sigma_trans_mm'] / t, 2)}, "
                  f"rot {_vec(r['sigma_rot_deg'] / rot, 2)}, offset {r['sigma_offset_ms'] / off:.2f}")  # fmt: skip
        if "ratio_trans" in r:
            off = f", offset {r['ratio_offset']:.2f}" if "ratio_offset" in r else ""
            print(f"  achieved / predicted: trans {_vec(r['ratio_trans'], 2)}, rot {_vec(r['ratio_rot'], 2)}{off}")
        print(f"  [motion] limits on the recorded hand motion: {r['limits']}")


if __name__ == "__main__":
    main()
