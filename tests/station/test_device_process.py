"""The device process's sender: the order of samples and events on its pipe."""

from __future__ import annotations

import os
import pickle
import threading
from typing import Any

from drivers.base import Sample
from station.capture.device_process import _DeviceChild
from tests.station.support.tick_devices import TickDriver


def _sample(seq: int) -> Sample:
    return Sample(host_ns=seq, stamp_ns=seq, device_ns=None, seq=seq, kind="pose", payload=None)


class _Pipe:
    """A pipe's sending end that, as the first batch goes out, lets the reader thread act: one more sample read,
    then the device failing (the window between the sender taking the batch and sending the events)."""

    def __init__(self) -> None:
        self.child: _DeviceChild | None = None
        self.sent: list[tuple[Any, ...]] = []

    def send_bytes(self, data: bytes) -> None:
        msg = pickle.loads(data)  # what the sender under test pickled
        self.sent.append(msg)
        if len(self.sent) == 1 and self.child is not None:
            self.child.outbox.append(_sample(2))
            self.child.events.append(("failed", "failed: checksum error", {}))
            self.child.done.set()


def test_a_failure_is_sent_after_every_sample_read_before_it() -> None:
    pipe = _Pipe()
    child = _DeviceChild(TickDriver(), pipe, threading.Event(), os.getpid(), 100)  # type: ignore[arg-type]
    pipe.child = child
    child.outbox.append(_sample(1))
    child.send_loop()
    order = [(m[0], [s.seq for s in m[1]] if m[0] == "samples" else None) for m in pipe.sent]
    seqs = [seq for kind, batch in order if kind == "samples" for seq in (batch or [])]
    failed_at = next(i for i, (kind, _) in enumerate(order) if kind == "failed")
    before = [seq for kind, batch in order[:failed_at] if kind == "samples" for seq in (batch or [])]
    assert seqs == [1, 2] and before == [1, 2], order  # sample 2 was read before the failure: it goes first
