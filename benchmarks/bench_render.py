"""What a frame of the camera twin costs: CPU per frame of the default simulated station's camera, by stage.

    python benchmarks/bench_render.py [--config sim] [--frames 120]

The station's camera (``station/configs/sim.toml``: 1280x720, rolling shutter of 30 us rows, 8 ms exposure,
supersample 2) rendered offline along two motions of 30 s: the ``--motion auto`` plan (which moves the board up to
the blur limit) and the scripted orbit. Per motion, ``--frames`` frames spread over the 30 s, each timed on its
own (``time.process_time``, one OpenCV thread, as in the render worker):

- poses: the sub-frame poses and the exposure plan (``SyntheticCameraDriver._exposure``), the motion's
  ``pose_at`` evaluated directly (the plan's ``MotionPlan.pose_at``, the world's orbit), as offline renders do;
- poses (ring): the same from a :class:`~drivers.sim.pose_ring.PoseRing` filled at 500 Hz along the motion, as
  the live commanded twin reads them (``station record --motion``: in the camera's device process);
- render: ``BoardRenderer.render_exposure`` (in the render worker); JPEG: ``encode_jpeg`` (in the render worker).

The table has the medians (and the means: the plan's frames differ) in ms, and the sub-frames and bands per frame.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.support import machine_line, markdown_table  # noqa: E402

EPOCH_NS = 1_700_000_000 * 1_000_000_000


def _camera(config: Any, pose_at: Any) -> Any:
    from drivers.sim.synthetic_camera import SyntheticCameraDriver

    options = {k: v for k, v in config.device("eye").options.items() if k != "render_process"}
    return SyntheticCameraDriver(pose_at=pose_at, **options)


def measure(config_name: str, n_frames: int) -> list[list[str]]:
    import cv2

    from calib import se3
    from drivers.sim.pose_ring import PoseRing
    from drivers.sim.render import encode_jpeg
    from station.config import load_config
    from station.motion.request import auto_request
    from station.sim.commanded import eye_T_target_commanded
    from station.sim.world import build_world

    cv2.setNumThreads(1)
    config = load_config(config_name)
    assert config.sim is not None, "needs a simulated station"
    world = build_world(config, EPOCH_NS)
    plan = auto_request(config, 30.0).plan
    e_e = config.sim.eye.stamp_error_s
    rows = []
    for name, flange in (
        ("--motion auto plan", lambda t: plan.pose_at(np.clip(t, 0.0, plan.duration_s))),
        ("scripted orbit", world.base_T_flange),
    ):

        def eye_at(t_ns: np.ndarray, flange: Any = flange) -> np.ndarray:
            return np.asarray(se3.inv(flange((np.asarray(t_ns) - EPOCH_NS) / 1e9 - e_e) @ world.X) @ world.target_pose)

        ring = PoseRing.create()
        try:
            t_ring = EPOCH_NS + np.round(np.arange(-1.0, 31.0, 1 / 500) * 1e9).astype(np.int64)
            for t, pose in zip(t_ring, flange((t_ring - EPOCH_NS) / 1e9), strict=True):
                ring.write(int(t), pose)
            direct, from_ring = _camera(config, eye_at), _camera(config, eye_T_target_commanded(world, ring, e_e))
            renderer = direct._params.build()
            stamps = EPOCH_NS + np.round(np.linspace(0.2, 29.8, n_frames) * 1e9).astype(np.int64)
            cost: dict[str, list[float]] = {"poses": [], "ring": [], "render": [], "jpeg": []}
            subs, bands = [], []
            for stamp in stamps:
                t0 = time.process_time()
                poses, exposure, gain = direct._exposure(int(stamp))
                t1 = time.process_time()
                from_ring._exposure(int(stamp))
                t2 = time.process_time()
                image = renderer.render_exposure(poses, exposure.band_rows, gain)
                t3 = time.process_time()
                encode_jpeg(image, direct.jpeg_quality)
                t4 = time.process_time()
                for key, dt in zip(cost, (t1 - t0, t2 - t1, t3 - t2, t4 - t3), strict=True):
                    cost[key].append(1e3 * dt)
                subs.append(exposure.n_sub)
                bands.append(exposure.n_bands)
        finally:
            ring.close()
        c = {k: np.asarray(v) for k, v in cost.items()}
        worker = c["render"] + c["jpeg"]
        rows.append(
            [name, str(n_frames), f"{np.mean(subs):.2f}", f"{np.mean(bands):.1f}"]
            + [f"{np.median(c[k]):.1f} ({np.mean(c[k]):.1f})" for k in cost]
            + [f"{np.median(worker):.1f} ({np.mean(worker):.1f})"]
        )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="sim", help="a simulated station's configuration (default sim)")
    ap.add_argument("--frames", type=int, default=120, help="frames per motion (default 120)")
    args = ap.parse_args()
    print(machine_line())
    header = ["motion", "frames", "sub-frames", "bands", "poses ms", "poses (ring) ms", "render ms", "JPEG ms",
              "render worker ms"]  # fmt: skip
    print("CPU per frame, median (mean):")
    print(markdown_table(header, measure(args.config, args.frames)))


if __name__ == "__main__":
    main()
