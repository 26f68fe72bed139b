"""The terminal UI for guided capture (``station tui``): :mod:`.app` (Textual, laid out by ``app.tcss``), its
:mod:`.widgets`, the capture :mod:`.coach`, the :mod:`.messages` posted to the UI thread, and the calibration of a
recording in a niced process (:mod:`.background`, :mod:`.outcome`).
"""
