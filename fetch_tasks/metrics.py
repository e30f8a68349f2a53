"""The numbers episodes are scored by: pose errors against the truth and success intervals.

Plain functions on plain data, shared by the episode loop, its recordings, the runner's
summaries, the tolerance map and the plots (they all import this; it imports none of them).
"""

from __future__ import annotations

import numpy as np

from perception.estimate import TubeEstimate
from sim.transforms import axis_angle_deg


def wilson_interval(successes: int, n: int) -> tuple[float, float]:
    """95 % Wilson score interval for a success rate (scipy's, exact at k = 0 and k = n).

    A hand-written formula gives 0.9999999999999999 for k = n at some n (4, 10, 19, ...),
    and an error bar drawn from it comes out a hair below zero; scipy returns 0.0 and 1.0
    exactly there. ``n == 0`` gives the uninformative (0, 1).
    """
    if n == 0:
        return (0.0, 1.0)
    from scipy.stats import binomtest  # local: scipy.stats takes seconds to import

    ci = binomtest(int(successes), int(n)).proportion_ci(confidence_level=0.95,
                                                         method="wilson")
    return (float(ci.low), float(ci.high))


def pose_errors(est: TubeEstimate, T_world_tube: np.ndarray) -> tuple[float, float]:
    """Position (mm) and axis (deg, sign-free: at most 90) errors of an estimate against
    the true pose ``T_world_tube`` (4x4), unrounded: the one formula of the records, the
    gymnasium env's info and the recordings."""
    return (float(np.linalg.norm(est.centre_world - T_world_tube[:3, 3]) * 1000),
            float(axis_angle_deg(est.axis_world, T_world_tube[:3, 2])))


def errors_to_truth(est: TubeEstimate | None, T_world_tube: np.ndarray) -> dict:
    """:func:`pose_errors` to the micrometre and the millidegree, as the records keep them;
    None for both without an estimate."""
    if est is None:
        return {"position_error_mm": None, "axis_error_deg": None}
    position_mm, axis_deg = pose_errors(est, T_world_tube)
    return {"position_error_mm": round(position_mm, 3), "axis_error_deg": round(axis_deg, 3)}
