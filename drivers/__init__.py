"""Device adapters (robots, trackers, cameras) and their simulated twins in :mod:`drivers.sim`.

Knows nothing of calibration: simulated devices are handed their motion as callables or parameters.
"""
