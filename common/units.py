"""Units of time. Stamps are stored as int64 nanoseconds; float seconds appear only inside the math."""

from __future__ import annotations

NS_PER_S = 1_000_000_000
NS_PER_MS = 1_000_000
NS_PER_US = 1_000
