"""The simulated station: twins of the devices, each serving the one simulated world (:mod:`calib.simulation`).

For a configuration with ``[sim]``, the hand device talks to its twin serving ``World.base_T_flange``: ``ur_rtde``
to a fake UR controller (its own process, real RTDE on the device's loopback address), ``kuka_udp`` to a simulated
controller (its own process) streaming datagrams from its loopback address (``peer_host``, default the driver's
``host``) to the driver's, ``ndi_serial`` to a simulated tracker (its own process) on a pseudo-terminal. The eye
device ``sim_camera`` renders the configured board from ``World.camera_T_target``. The world's epoch is the
station's start on the host clock, so world time ``t = (host_ns - epoch_ns) / 1e9``. With
``[station] setup = "eye-to-hand"`` the world is an eye-to-hand one: the camera twin stands still and the board
is rendered where the flange carries it (the same relative motion, :mod:`calib.simulation`).

- :mod:`.world`: the world of a configuration and the ground truth a recording carries.
- :mod:`.twins`: starting the twins and pointing the drivers at them.
- :mod:`.ur`: the fake UR controller's view of the world.
"""
