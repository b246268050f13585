"""The SLAM back end: a 2D pose graph solved incrementally by GTSAM's iSAM2.

Nodes are keyframe poses of ``base_link`` in ``map``; factors are the prior on the
first keyframe (the operator's start pose), scan-match factors between consecutive
keyframes and loop-closure factors (robust, Huber) between a keyframe and an older one.
GTSAM's ``Pose2`` tangent is (x, y, θ) in the *later* pose's frame, so covariances
measured in ``map`` axes are rotated into it here.
"""

from __future__ import annotations

import math

import gtsam
import numpy as np
from numpy.typing import NDArray

from amber.common.geometry import SE2

FloatArray = NDArray[np.float64]


def to_gtsam(pose: SE2) -> gtsam.Pose2:
    """SE2 → ``gtsam.Pose2``."""
    return gtsam.Pose2(pose.x, pose.y, pose.yaw)


def from_gtsam(pose: gtsam.Pose2) -> SE2:
    """``gtsam.Pose2`` → SE2."""
    return SE2(float(pose.x()), float(pose.y()), float(pose.theta()))


def local_covariance(cov_map: FloatArray, yaw: float) -> FloatArray:
    """A pose covariance in ``map`` axes (x, y, yaw) → in the pose's own axes."""
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    return np.asarray(rot @ cov_map @ rot.T, dtype=np.float64)


class PoseGraph:
    """Keyframe poses, their factors and the iSAM2 solver.

    Args:
        start: Pose of keyframe 0 in ``map`` (m, rad).
        start_sigmas: Std devs (x, y, yaw) of its prior, m / rad.
    """

    def __init__(self, start: SE2, start_sigmas: tuple[float, float, float]) -> None:
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(0.001)
        params.relinearizeSkip = 1
        self._isam = gtsam.ISAM2(params)
        self._pending = gtsam.NonlinearFactorGraph()
        self._values = gtsam.Values()
        self._pending.add(
            gtsam.PriorFactorPose2(
                0, to_gtsam(start), gtsam.noiseModel.Diagonal.Sigmas(np.array(start_sigmas))
            )
        )
        self._values.insert(0, to_gtsam(start))
        self.poses: list[SE2] = [start]
        self.loops: list[tuple[int, int]] = []
        self.optimize()

    def __len__(self) -> int:
        return len(self.poses)

    def add_node(
        self, initial: SE2, relative: SE2, covariance: FloatArray, previous: int | None = None
    ) -> int:
        """A new keyframe tracked from node ``previous`` (default: the last one):
        ``relative`` = previous⁻¹ · new, with its covariance in the new pose's axes.
        Returns the node's index."""
        key = len(self.poses)
        before = key - 1 if previous is None else previous
        self._pending.add(
            gtsam.BetweenFactorPose2(
                before, key, to_gtsam(relative), gtsam.noiseModel.Gaussian.Covariance(covariance)
            )
        )
        self._values.insert(key, to_gtsam(initial))
        self.poses.append(initial)
        return key

    def add_loop(
        self, older: int, newer: int, relative: SE2, covariance: FloatArray, huber_k: float
    ) -> None:
        """A loop closure: ``relative`` = pose(older)⁻¹ · pose(newer), covariance in the
        newer pose's axes, under a Huber kernel (a wrong closure costs linearly)."""
        noise = gtsam.noiseModel.Robust.Create(
            gtsam.noiseModel.mEstimator.Huber.Create(huber_k),
            gtsam.noiseModel.Gaussian.Covariance(covariance),
        )
        self._pending.add(gtsam.BetweenFactorPose2(older, newer, to_gtsam(relative), noise))
        self.loops.append((older, newer))

    def optimize(self, extra_iterations: int = 0) -> float:
        """Run iSAM2 on what was added; returns the largest pose change, m."""
        self._isam.update(self._pending, self._values)
        for _ in range(extra_iterations):
            self._isam.update()
        self._pending = gtsam.NonlinearFactorGraph()
        self._values = gtsam.Values()
        estimate = self._isam.calculateEstimate()
        moved = 0.0
        for key in range(len(self.poses)):
            pose = from_gtsam(estimate.atPose2(key))
            moved = max(moved, pose.distance(self.poses[key]))
            self.poses[key] = pose
        return moved

    def marginal_covariance(self, key: int) -> FloatArray:
        """Covariance of node ``key`` in its own axes (x, y, yaw)."""
        return np.asarray(self._isam.marginalCovariance(key), dtype=np.float64)
