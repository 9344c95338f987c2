"""The simulator: the world every robot lives in, and the process that plays it.

Pure models (time, parameters and an ``np.random.Generator`` in; no clocks, no sockets):
:mod:`sim.kinematics` (omni robot, double integrator), :mod:`sim.uwb` (two-way ranging),
:mod:`sim.obstacles` (line of sight, ray casting), :mod:`sim.lidar`, and
:mod:`sim.world`, which steps them all as numpy arrays over all robots. The shell
(:mod:`sim.shell`, ``python -m sim``) owns the clock and the bus; :mod:`sim.params`
lists every scenario parameter for ``--help``.
"""
