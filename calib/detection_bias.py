"""The floor of the view-dependent corner detection bias, apart from the corner refinement that propagates it
(:mod:`calib.refine_corners`), so the motion planner's noise model reads it without importing the refinement."""

#: floor of the view-dependent detection bias, px per unit of board tilt (docs/calibration_accuracy.md): the
#: corners the station's rendered camera twin yields are displaced, frame by frame, by -0.0172 +- 0.0017 px times
#: the image components (n_x, n_y) of the board normal in the camera (regression of the frame-mean corner error
#: on the normal, 12 seeds x 1,800 frames: -0.014 to -0.021 px, R^2 0.15-0.24; the perpendicular mode 0.001 px
#: rms). The fit absorbs such a bias into X instead of leaving it in the residuals, so no sandwich sees it; it is
#: propagated as a systematic error of that size (:func:`calib.refine_corners._bias_floor`)
DETECTION_BIAS_FLOOR_PX = 0.017
