"""Localization service: occupancy maps (ROS map_server format), mapping from simulated
lidar, and AMCL (KLD-sampling MCL with a likelihood field) plus scan-to-map refinement.

The library core (no Zenoh) is :mod:`.occupancy`, :mod:`.likelihood`, :mod:`.motion`,
:mod:`.amcl`, :mod:`.refine`, :mod:`.mapping`; :mod:`.node` wires it to the bus.
"""
