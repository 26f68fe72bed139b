"""A terminal progress line for long steps (board detection): redrawn in place on a terminal, sparse otherwise."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class ProgressLine:
    """``progress(stage, done, total)`` callback printing ``detect  312/600 frames  52%  45.3 frames/s``."""

    def __init__(self, stream: TextIO | None = None, unit: str = "frames") -> None:
        self.stream = stream or sys.stderr
        self.unit = unit
        self.tty = self.stream.isatty()
        self._start: dict[str, float] = {}
        self._last_pct: dict[str, int] = {}

    def __call__(self, stage: str, done: int, total: int) -> None:
        now = time.perf_counter()
        start = self._start.setdefault(stage, now)
        rate = done / (now - start) if now > start else 0.0
        pct = int(100 * done / total) if total else -1
        text = f"{stage:<10} {done:>6}" + (f"/{total} {self.unit} {pct:3d}%" if total else f" {self.unit}")
        text += f"  {rate:6.1f} {self.unit}/s"
        if self.tty:
            end = "\n" if total and done >= total else ""
            self.stream.write("\r" + text + end)
            self.stream.flush()
        elif pct < 0 or pct // 25 != self._last_pct.get(stage, -1) // 25 or done == total:
            self._last_pct[stage] = pct
            self.stream.write(text + "\n")
            self.stream.flush()
