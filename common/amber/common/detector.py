"""What the gamma detector's datasheet says: sensitivity and dead time.

These are the instrument's calibration figures, the same for the sim that synthesises
its readings and the mission that interprets them, as a real survey's software uses
the datasheet of the probe it reads. The physics of how radiation reaches the detector
is *not* here: the sim (``amber.services.sim.radiation``) and the source estimator
(``amber.services.scan_mission.estimate``) each have their own model of it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray


@dataclass(frozen=True)
class DetectorDatasheet:
    """Calibration of the detector.

    Attributes:
        sensitivity_cps_per_usv_h: Counts per second per µSv/h (Cs-137, 662 keV, on
            the detector axis). 100 is the order of a small (≈ 10 cm³) CsI(Tl)/NaI(Tl)
            probe; a Geiger–Müller tube gives ~1–3. At the 0.1 µSv/h background it gives
            10 counts per second.
        dead_time_s: Non-paralysable dead time per recorded count, s. A few µs is the
            order of a scintillation probe with its shaping electronics (Knoll,
            *Radiation Detection and Measurement*, 4th ed., §4.VII); at the 0.5 mSv/h of a
            5 µSv/h source 10 cm away (50 000 cps) 5 µs loses 20 % of the counts.
        angular_response: Relative efficiency (1 on the +z axis) for a source at the
            given angle from the axis, (degrees, 1), as a datasheet's polar table gives it
            at 45° steps (the probe housing shades its back).
    """

    sensitivity_cps_per_usv_h: float = 100.0
    dead_time_s: float = 5e-6
    angular_response: tuple[tuple[float, float], ...] = (
        (0.0, 1.00),
        (45.0, 0.96),
        (90.0, 0.85),
        (135.0, 0.74),
        (180.0, 0.70),
    )

    def relative_efficiency(self, cos_theta: ArrayLike) -> NDArray[np.float64]:
        """The angular response table interpolated linearly in angle, 1."""
        angle = np.degrees(np.arccos(np.clip(np.asarray(cos_theta, dtype=np.float64), -1, 1)))
        table = np.array(self.angular_response)
        return np.asarray(np.interp(angle, table[:, 0], table[:, 1]), dtype=np.float64)


DETECTOR = DetectorDatasheet()
"""The detector on AMBER's arm."""

DEFAULT_SENSITIVITY_CPS_PER_USV_H = DETECTOR.sensitivity_cps_per_usv_h
"""Detector sensitivity, counts per second per µSv/h (:data:`DETECTOR`)."""


def counts_to_dose_rate(
    counts: int,
    dwell_s: float,
    *,
    sensitivity_cps_per_usv_h: float = DETECTOR.sensitivity_cps_per_usv_h,
) -> float:
    """Dose rate the instrument reports (µSv/h) for ``counts`` over ``dwell_s`` s."""
    return counts / (dwell_s * sensitivity_cps_per_usv_h)
