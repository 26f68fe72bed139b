"""A recording calibrated: inputs, intrinsics, detection, CHESS and its validation (:mod:`.calibrate`).

:mod:`.options` are the calibration's command-line options, :mod:`.batch` calibrates many recordings (in processes
or on a Dask cluster, :mod:`.cluster`).
"""
