"""Images to camera poses: the calibration target (:mod:`~calib.vision.board`), its detection and PnP
in one image (:mod:`~calib.vision.target`), tracked along a stream (:mod:`~calib.vision.tracking`), a stream's
detection in worker processes (:mod:`~calib.vision.detection`), camera intrinsics
(:mod:`~calib.vision.intrinsics`) and the exposure of each frame (:mod:`~calib.vision.exposure`: mid-exposure
stamps, blurred frames, rolling shutter).

OpenCV on images and detections; the pose pipeline (:mod:`calib.pipeline`) never imports it, it takes the poses
these modules produce. Import the module you need: this package imports nothing itself.
"""
