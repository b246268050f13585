"""Mapping service: online 2D lidar SLAM and frontier exploration.

The library core (no Zenoh) is :mod:`.matcher` (correlative + point-to-line scan
matching), :mod:`.posegraph` (GTSAM iSAM2), :mod:`.grid` (log-odds occupancy),
:mod:`.slam` (front end, keyframes, loop closures, grid rebuilds), :mod:`.frontiers` and
:mod:`.explorer` (frontier exploration); :mod:`.node` wires it to the bus.
"""
