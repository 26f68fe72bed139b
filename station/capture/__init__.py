"""Capture: each device read in a process of its own, its samples written to a recording.

- :mod:`.acquisition`: the device processes and the channel from them (:mod:`.device_process` is their body).
- :mod:`.live`: the live numbers of each stream (rates, gaps, latency, the newest image) for the UI and the coach.
- :mod:`.recorder`: a recording subscribed to a source's streams: bounded queues, stalls, failures, the result;
  :mod:`.writer_thread` writes the queues into the file (log_time order, statistics, crash safety).
- :mod:`.inprocess`: each device read by a thread of this process, the recorder's source in tests and
  ``bench_record.py --mode inprocess``.
- :mod:`.session`: the TUI's continuous stream, written to a file between two presses of ``r``.
- :mod:`.headless`: ``station record``: one recording for a duration or until stopped.
- :mod:`.live_detection`: the board detected in the recorded frames while recording, by a worker process at the
  lowest priority (:mod:`.detect_worker` is its body); the recorder writes the detections into the file.
"""
