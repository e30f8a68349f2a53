"""fetchbench-classical: a classical (non-learned) tube pose estimator for fetchbench.

The "traditional" baseline against the learned two-stage estimator: the tube is
segmented by colour (bright and unsaturated against the reddish regolith), its image
line is triangulated from the NavCam stereo pair, and at the wrist it is back-projected
onto the plane at the NavCam estimate's height. Nothing is trained and no weights are
loaded. The axis's sign is arbitrary: the seal-cap end is not told from the closed end.

Registered as the ``classical`` entry point of the ``fetchbench.estimators`` group.
"""

from fetchbench_classical.estimator import ClassicalEstimator

__all__ = ["ClassicalEstimator", "make_estimator"]


def make_estimator() -> ClassicalEstimator:
    """Classical baseline, nothing learned: colour segmentation, NavCam stereo lines, wrist
    back-projection."""
    return ClassicalEstimator()
