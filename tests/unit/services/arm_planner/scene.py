"""Scene helpers of the arm planner tests: wall-facing poses and wall point clouds."""

from __future__ import annotations

import numpy as np


def facing_wall(x: float, y: float, z: float) -> np.ndarray:
    """Detector pose at (x, y, z) in base_link with its axis along +x (towards a wall)."""
    pose = np.eye(4)
    pose[:3, :3] = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    pose[:3, 3] = (x, y, z)
    return pose


def wall_cloud(x_wall: float, spacing: float = 0.02) -> np.ndarray:
    """Points of a 3 m × 2.2 m wall face at x = x_wall (base_link), m."""
    ys, zs = np.meshgrid(np.arange(-1.5, 1.5, spacing), np.arange(0.0, 2.2, spacing))
    return np.stack([np.full(ys.size, x_wall), ys.ravel(), zs.ravel()], axis=1)
