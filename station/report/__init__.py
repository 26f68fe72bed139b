"""Presenting a calibration: the HTML report (:mod:`.html` from :mod:`.blocks`, :mod:`.charts`, :mod:`.tables`,
drawn by :mod:`.figures`), the terminal text (:mod:`.text`), exports for ROS, URDF and UR (:mod:`.exports`), the
files a calibration writes (:mod:`.outputs`) and the comparison with a simulation's truth (:mod:`.scoring`).
"""
