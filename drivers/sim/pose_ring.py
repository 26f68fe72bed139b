"""The obeying UR twin's actual pose, shared between processes: a ring of timed poses in shared memory.

The fake controller's process (:mod:`drivers.sim.ur_obey`) writes ``(t_ns, base_T_flange)`` once per controller
tick; the camera twin reads the pose at the instants it renders (:meth:`PoseRing.poses_at`), so both show one
simulated world driven by the robot's commands. One writer, any number of readers, no lock: a record is written
before the count that publishes it, and a reader uses only the newest half of the ring (a record it reads is at
least ``capacity / 2`` ticks from being overwritten).

Layout of the block: ``int64 count``, then ``capacity`` records of ``int64 t_ns`` and ``capacity x 12 float64``
(the top three rows of the pose, row-major).
"""

from __future__ import annotations

from multiprocessing import shared_memory

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from drivers.errors import DriverError

FloatArray = NDArray[np.float64]

#: records in a ring: 2 minutes at 500 Hz, of which a reader sees the newest minute
DEFAULT_CAPACITY = 1 << 16


class PoseRing:
    """A shared-memory ring of timed poses (module docstring); :meth:`create` in one process, :meth:`attach` in
    the others (children of the creator), :meth:`close` everywhere (the creator's unlinks the block)."""

    def __init__(self, shm: shared_memory.SharedMemory, capacity: int, owner: bool) -> None:
        self._shm = shm
        self.capacity = capacity
        self.owner = owner
        buf = shm.buf
        self._count = np.ndarray((1,), dtype=np.int64, buffer=buf, offset=0)
        self._t_ns = np.ndarray((capacity,), dtype=np.int64, buffer=buf, offset=8)
        self._poses = np.ndarray((capacity, 12), dtype=np.float64, buffer=buf, offset=8 + 8 * capacity)

    @property
    def name(self) -> str:
        return self._shm.name

    @classmethod
    def create(cls, capacity: int = DEFAULT_CAPACITY) -> PoseRing:
        if capacity < 16:
            raise DriverError(f"a pose ring needs at least 16 records, got {capacity}")
        shm = shared_memory.SharedMemory(create=True, size=8 + capacity * (8 + 12 * 8))
        ring = cls(shm, capacity, owner=True)
        ring._count[0] = 0
        return ring

    @classmethod
    def attach(cls, name: str, capacity: int = DEFAULT_CAPACITY) -> PoseRing:
        try:
            shm = shared_memory.SharedMemory(name=name)
        except FileNotFoundError:
            raise DriverError(f"pose ring {name!r} does not exist (its creator has gone)") from None
        # Python < 3.13 registers an attached block with the resource tracker too; a spawn child shares its
        # parent's tracker, so the registration is the creator's, which unlinks (and unregisters) it.
        return cls(shm, capacity, owner=False)

    def write(self, t_ns: int, pose: FloatArray) -> None:
        """Append the pose ``(4, 4)`` at host instant ``t_ns`` (increasing)."""
        i = int(self._count[0]) % self.capacity
        self._t_ns[i] = t_ns
        self._poses[i] = pose[:3, :].reshape(12)
        self._count[0] += 1

    @property
    def count(self) -> int:
        return int(self._count[0])

    def _window(self) -> tuple[int, int]:
        """The newest half of the ring as logical record numbers ``[first, count)`` (record ``k`` is stored at
        ``k % capacity``)."""
        count = int(self._count[0])
        n = min(count, self.capacity // 2)
        if n == 0:
            raise DriverError("pose ring is empty: the controller has not published a pose yet")
        return count - n, count

    def _search(self, first: int, count: int, query: NDArray[np.int64]) -> NDArray[np.int64]:
        """For each instant of ``query``, the number of records of ``[first, count)`` stamped at or before it
        (``searchsorted(times, query, side="right")`` over the window), read in place: the window is one
        stretch of the ring or two (wrapped), and copying all of it cost the camera twin milliseconds a call."""
        a, b = first % self.capacity, count % self.capacity
        if a < b or b == 0:
            return np.searchsorted(self._t_ns[a : b or self.capacity], query, side="right")
        head, tail = self._t_ns[a:], self._t_ns[:b]
        in_head = np.searchsorted(head, query, side="right")
        return np.where(in_head < len(head), in_head, len(head) + np.searchsorted(tail, query, side="right"))

    def poses_at(self, t_ns: NDArray[np.int64]) -> FloatArray:
        """Poses ``(N, 4, 4)`` at host instants ``t_ns : (N,)``: interpolated between neighbouring records (linear
        position, slerp), held at the oldest / newest record outside them."""
        first, count = self._window()
        query = np.asarray(t_ns, dtype=np.int64).reshape(-1)
        n = count - first
        j = np.clip(self._search(first, count, query) - 1, 0, n - 1)
        k = np.minimum(j + 1, n - 1)
        slot_j, slot_k = (first + j) % self.capacity, (first + k) % self.capacity
        t_j, t_k = self._t_ns[slot_j], self._t_ns[slot_k]
        rows_j, rows_k = self._poses[slot_j].reshape(-1, 3, 4), self._poses[slot_k].reshape(-1, 3, 4)
        out = np.zeros((len(query), 4, 4))
        out[:, 3, 3] = 1.0
        span = (t_k - t_j).astype(np.float64)
        frac = np.where(span > 0, np.clip((query - t_j) / np.where(span > 0, span, 1.0), 0.0, 1.0), 0.0)
        out[:, :3, 3] = rows_j[:, :, 3] + frac[:, None] * (rows_k[:, :, 3] - rows_j[:, :, 3])
        # slerp, vectorised: R_j exp(frac log(R_j^T R_k)) (a Python loop of Slerp objects cost the camera twin
        # milliseconds per frame of a rolling shutter's many instants)
        r_j = Rotation.from_matrix(rows_j[:, :, :3])
        step = (r_j.inv() * Rotation.from_matrix(rows_k[:, :, :3])).as_rotvec()
        out[:, :3, :3] = (r_j * Rotation.from_rotvec(step * frac[:, None])).as_matrix()
        return out

    def close(self) -> None:
        """Release this process's mapping (twice is harmless)."""
        if self._shm is None:
            return
        del self._count, self._t_ns, self._poses
        self._shm.close()
        if self.owner:
            self._shm.unlink()
        self._shm = None  # type: ignore[assignment]
