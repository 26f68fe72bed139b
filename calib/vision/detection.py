"""Target detection along a stream (:func:`detect_stream`): the board in every frame (:mod:`calib.vision.target`),
searched where the previous frames put it (:mod:`calib.vision.tracking`), collected in a :class:`DetectionSet`.

The stream is cut into chunks detected by worker processes (forkserver or spawn start, one OpenCV detector per
process, ``cv2.setNumThreads(1)`` in each worker), in order, with a progress callback called in the caller's
process.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import time
from collections import Counter, deque
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from calib.errors import DetectionError
from calib.streams import PoseStream
from calib.vision.board import BoardSpec
from calib.vision.target import Detection, DetectionConfig, ImageInput, TargetDetector, checked_intrinsics
from calib.vision.tracking import SequenceDetector

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
ProgressCallback = Callable[[int, int], None]


@dataclass(frozen=True, eq=False)
class DetectionSet:
    """The usable frames of a stream and why the others were rejected.

    Attributes
    ----------
    t_ns : (M,) int64 timestamps of the usable frames, as given.
    target_T_eyes : (M, 4, 4) camera poses in the board frame, or None when detected without intrinsics.
    rms_px : (M,) reprojection RMS per usable frame (NaN without intrinsics).
    n_corners : (M,) corners per usable frame.
    reasons : rejected frames per reason (keys from :data:`calib.vision.target.REASONS`).
    frames_total : frames looked at.
    image_points, object_points, corner_ids : per usable frame, (N_k, 2) pixels, (N_k, 3) metres, (N_k,) ids.
    image_size : (width, height) of the usable frames, or None when there are none.
    elapsed_s : wall time of the detection.
    processes : worker processes used (1: in the caller's process).
    frames_tracked : frames found where the previous frames predicted them (:mod:`calib.vision.tracking`).
    """

    t_ns: NDArray[np.int64]
    target_T_eyes: FloatArray | None
    rms_px: FloatArray
    n_corners: NDArray[np.int64]
    reasons: Counter[str]
    frames_total: int
    image_points: list[FloatArray] = field(repr=False)
    object_points: list[FloatArray] = field(repr=False)
    corner_ids: list[NDArray[np.int64]] = field(repr=False)
    image_size: tuple[int, int] | None
    elapsed_s: float
    processes: int = 1
    frames_tracked: int = 0

    def __len__(self) -> int:
        return len(self.t_ns)

    @property
    def frames_per_s(self) -> float:
        return self.frames_total / self.elapsed_s if self.elapsed_s > 0 else float("inf")

    def views(self) -> list[tuple[FloatArray, FloatArray]]:
        """``(image_points, object_points)`` per usable frame: the input of intrinsic calibration."""
        return list(zip(self.image_points, self.object_points, strict=True))

    def summary(self) -> str:
        """``"412 of 500 frames usable (rejected: 60 no board, 28 too few corners)"``."""
        rejected = ", ".join(f"{n} {r}" for r, n in self.reasons.most_common())
        return f"{len(self)} of {self.frames_total} frames usable" + (f" (rejected: {rejected})" if rejected else "")

    def to_stream(self, name: str = "eye") -> PoseStream:
        """The ``target_T_eye`` pose stream of the usable frames.

        Raises
        ------
        DetectionError : detected without intrinsics, or fewer than 2 usable frames.
        """
        if self.target_T_eyes is None:
            raise DetectionError("the frames were detected without intrinsics: there are no camera poses")
        if len(self) < 2:
            raise DetectionError(f"only {self.summary()}: need at least 2 camera poses")
        return PoseStream(self.t_ns, self.target_T_eyes, name, (self.summary(),))


Frame = tuple[int, ImageInput]

_worker_detector: TargetDetector | None = None


def _init_worker(spec: BoardSpec, K: FloatArray | None, D: FloatArray | None, config: DetectionConfig) -> None:
    global _worker_detector
    cv2.setNumThreads(1)  # one process per core: OpenCV's own threads would only compete
    _worker_detector = TargetDetector(spec, K, D, config)


def _detect_sequence(detector: TargetDetector, times: list[int], images: list[ImageInput]) -> list[Detection]:
    """Consecutive frames, each predicted from the ones before it (calib.vision.tracking) when the config says so."""
    seq = SequenceDetector(detector)
    return [seq.detect(t, img) for t, img in zip(times, images, strict=True)]


def _detect_chunk(times: list[int], images: list[ImageInput]) -> list[Detection]:
    if _worker_detector is None:  # pragma: no cover - the initializer always runs first
        raise RuntimeError("detection worker used before its initializer ran")
    return _detect_sequence(_worker_detector, times, images)


def _chunks(frames: Iterable[Frame], size: int) -> Iterable[tuple[list[int], list[ImageInput]]]:
    t_chunk: list[int] = []
    data_chunk: list[ImageInput] = []
    for t_ns, data in frames:
        t_chunk.append(int(t_ns))
        data_chunk.append(data)
        if len(t_chunk) == size:
            yield t_chunk, data_chunk
            t_chunk, data_chunk = [], []
    if t_chunk:
        yield t_chunk, data_chunk


def _start_method() -> str:
    # Never fork: the caller may run threads (recorder, UI) and OpenCV keeps thread pools of its own.
    return "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"


def detect_stream(
    frames: Sequence[Frame] | Iterable[Frame],
    spec: BoardSpec,
    K: ArrayLike | None = None,
    D: ArrayLike | None = None,
    *,
    config: DetectionConfig | None = None,
    processes: int | None = None,
    progress: ProgressCallback | None = None,
    chunk_size: int = 30,
) -> DetectionSet:
    """Detect the board in every frame of a stream, in parallel, keeping the frames' order: the
    :class:`DetectionSet` of :func:`detect_frames` (same parameters)."""
    clock = time.perf_counter()
    n_proc = (os.cpu_count() or 1) if processes is None else int(processes)
    times, results = detect_frames(frames, spec, K, D, config=config, processes=processes, progress=progress,
                                   chunk_size=chunk_size)  # fmt: skip
    out = assemble_detections(times, results, K is not None, time.perf_counter() - clock, n_proc)
    logger.info("detection: %s in %.1f s (%.1f frames/s, %d processes)", out.summary(), out.elapsed_s,
                out.frames_per_s, n_proc)  # fmt: skip
    return out


def detect_frames(
    frames: Sequence[Frame] | Iterable[Frame],
    spec: BoardSpec,
    K: ArrayLike | None = None,
    D: ArrayLike | None = None,
    *,
    config: DetectionConfig | None = None,
    processes: int | None = None,
    progress: ProgressCallback | None = None,
    chunk_size: int = 30,
) -> tuple[list[int], list[Detection]]:
    """Detect the board in every frame of a stream, in parallel: the frames' times and their detections, in the
    frames' order.

    Parameters
    ----------
    frames : ``(t_ns, data)`` pairs: int64 nanosecond timestamps and encoded image bytes (or uint8 arrays).
        An iterator is consumed lazily: at most ``2 * processes`` chunks are held in memory.
    spec : the board.
    K, D : intrinsics for the poses; without ``K`` only corners are returned (for :mod:`calib.vision.intrinsics`).
    config : detector thresholds.
    processes : worker processes (default ``os.cpu_count()``); 1 detects in the caller's process.
    progress : ``progress(frames_done, frames_total)`` called in the caller's process after every chunk;
        ``frames_total`` is 0 when ``frames`` has no length.
    chunk_size : frames per task sent to a worker (a worker tracks the board within a chunk: its first frame is
        detected from scratch).

    Raises
    ------
    DetectionError : bad intrinsics or thresholds, or usable frames of different image sizes.
    """
    config = config or DetectionConfig()
    k, d = checked_intrinsics(K, D)
    n_proc = (os.cpu_count() or 1) if processes is None else int(processes)
    if n_proc < 1 or chunk_size < 1:
        raise DetectionError(f"processes and chunk_size must be >= 1, got {processes} and {chunk_size}")
    total = len(frames) if isinstance(frames, Sequence) else 0
    times: list[int] = []
    results: list[Detection] = []

    def collect(t_chunk: list[int], dets: list[Detection]) -> None:
        times.extend(t_chunk)
        results.extend(dets)
        if progress is not None:
            progress(len(results), total)

    if n_proc == 1:
        sequence = SequenceDetector(TargetDetector(spec, k, d, config))
        for t_chunk, data_chunk in _chunks(frames, chunk_size):
            collect(t_chunk, [sequence.detect(t, img) for t, img in zip(t_chunk, data_chunk, strict=True)])
    else:
        ctx = multiprocessing.get_context(_start_method())
        pool = ProcessPoolExecutor(n_proc, mp_context=ctx, initializer=_init_worker, initargs=(spec, k, d, config))
        pending: deque[tuple[list[int], Future[list[Detection]]]] = deque()
        try:
            for t_chunk, data_chunk in _chunks(frames, chunk_size):
                pending.append((t_chunk, pool.submit(_detect_chunk, t_chunk, data_chunk)))
                while len(pending) > 2 * n_proc:
                    t_done, fut = pending.popleft()
                    collect(t_done, fut.result())
            while pending:
                t_done, fut = pending.popleft()
                collect(t_done, fut.result())
        except BrokenProcessPool as exc:
            raise DetectionError(
                f"a detection worker process died after {len(results)} frames ({exc}); "
                "run with processes=1 to see the failure in this process"
            ) from exc
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
    return times, results


def assemble_detections(
    times: list[int], dets: list[Detection], with_pose: bool, elapsed_s: float, n_proc: int
) -> DetectionSet:
    """The :class:`DetectionSet` of frames at ``times`` (ns) with detections ``dets``, in that order; ``with_pose``:
    the frames were detected with intrinsics; ``elapsed_s`` and ``n_proc`` say how long it took on how many
    processes. :class:`DetectionError` when the usable frames have different image sizes."""
    reasons: Counter[str] = Counter(d.reason for d in dets if not d.ok and d.reason is not None)
    good = [i for i, d in enumerate(dets) if d.ok]
    sizes = {dets[i].image_size for i in good}
    if len(sizes) > 1:
        raise DetectionError(f"the usable frames have different image sizes: {sorted(s for s in sizes if s)}")
    poses = np.array([dets[i].target_T_eye for i in good]).reshape(-1, 4, 4) if with_pose else None
    return DetectionSet(
        t_ns=np.array([times[i] for i in good], dtype=np.int64),
        target_T_eyes=poses,
        rms_px=np.array([dets[i].reprojection_rms_px for i in good], dtype=np.float64),
        n_corners=np.array([dets[i].n_corners for i in good], dtype=np.int64),
        reasons=reasons,
        frames_total=len(dets),
        image_points=[dets[i].image_points for i in good],
        object_points=[dets[i].object_points for i in good],
        corner_ids=[dets[i].corner_ids for i in good],
        image_size=next(iter(sizes)) if sizes else None,
        elapsed_s=elapsed_s,
        processes=n_proc,
        frames_tracked=sum(1 for d in dets if d.tracked),
    )
