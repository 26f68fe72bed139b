"""Capture: each device read in a process of its own, its samples written to a recording.

- :mod:`.acquisition`: the device processes and the channel from them (:mod:`.device_process` is their body).
- :mod:`.live`: the live numbers of each stream (rates, gaps, latency, the newest image) for the UI and the coach.
- :mod:`.recorder`: the writer thread, its bounded queues, statistics and crash safety.
- :mod:`.session`: the TUI's continuous stream, written to a file between two presses of ``r``.
- :mod:`.headless`: ``station record``: one recording for a duration or until stopped.
"""
