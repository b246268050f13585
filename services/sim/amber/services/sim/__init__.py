"""The MuJoCo simulation service.

``core`` (:class:`~amber.services.sim.core.Simulation`, :class:`~amber.services.sim.core.SimConfig`)
is the library: model, sensors, actuation, no bus. ``model`` builds the MjSpec,
``odometry`` and ``trajectory`` are pure helpers, ``runner`` schedules streams and
paces the loop, ``node`` wires it to Zenoh (``amber service sim``).
"""
