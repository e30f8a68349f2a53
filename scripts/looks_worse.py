"""Where the looks made the grasped estimate worse than the NavCam one, by direction.

    python scripts/looks_worse.py RUN_DIR [RUN_DIR ...] [--threshold-mm 5]

Reads the learned episodes of ``fetchbench run`` folders (``results.jsonl``) and, for
each episode whose grasped estimate is more than ``--threshold-mm`` worse than the
NavCam estimate the arm went for (the "worse after looks" share of ``summary.md``),
splits both errors into along the true axis, across it (horizontal) and height. The
grasp closes across the axis and takes its fingertip height from the ground map, so
the directions do not weigh the same for a pickup.

It also plays :func:`fetch_tasks.closed_loop.settle` again on each episode's stored
estimates (NavCam target and wrist looks, with their covariances) and reports how many
it reproduces: a check that the records describe the loop's decision, and a harness
for trying a look policy on stored episodes in seconds (the truth is used here for
scoring only, as in the run's own scoring). ``--changed`` lists the episodes whose
replayed grasped estimate differs from the recorded one (a changed ``settle()`` against
the run's), with both errors in 3D and horizontally; run it from a checkout of the
other rule (``PYTHONPATH=``) to replay that one.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from fetch_tasks.closed_loop import settle
from fetch_tasks.runner import read_results


def split(centre: np.ndarray, true_centre: np.ndarray, true_axis: np.ndarray
          ) -> tuple[float, float, float]:
    """(along, across, height) error in mm: along and across the true axis's horizontal
    direction, and vertical."""
    e = (np.asarray(centre) - true_centre) * 1000
    a = np.array([true_axis[0], true_axis[1], 0.0])
    a = a / max(np.linalg.norm(a), 1e-9)
    return abs(float(e @ a)), abs(float(e @ np.array([-a[1], a[0], 0.0]))), float(e[2])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", type=Path)
    p.add_argument("--threshold-mm", type=float, default=5.0)
    p.add_argument("--changed", action="store_true",
                   help="list the episodes whose replayed grasped estimate differs")
    args = p.parse_args()
    n = replayed = 0
    worse, changed = [], []
    for run in args.runs:
        for r in read_results(run / "results.jsonl")[0]:
            per = r.perception
            if per is None or r.position_error_mm is None or r.navcam_position_error_mm is None:
                continue
            tc, ta = np.array(r.true_centre), np.array(r.true_axis)
            navs = per.navcam.tube_estimates()
            nav = min(navs, key=lambda e: abs(np.linalg.norm(e.centre_world - tc) * 1000
                                              - r.navcam_position_error_mm))
            looks = [w.tube_estimate() for w in per.wrist]
            n += 1
            if looks:
                s = settle(nav, looks[:1], final=len(looks) == 1)
                if s.estimate is None or len(looks) > 1:
                    s = settle(nav, looks[:2], final=True)
                again = float(np.linalg.norm(s.estimate.centre_world - tc) * 1000)
                if abs(again - r.position_error_mm) < 0.05:
                    replayed += 1
                else:
                    changed.append((r.scenario, r.seed, r.success, r.position_error_mm, again,
                                    np.hypot(*split(r.estimated_centre, tc, ta)[:2]),
                                    np.hypot(*split(s.estimate.centre_world, tc, ta)[:2])))
            else:
                replayed += 1
            if r.position_error_mm - r.navcam_position_error_mm > args.threshold_mm:
                worse.append((r.scenario, r.seed, r.success, r.estimate_source,
                              split(nav.centre_world, tc, ta),
                              split(r.estimated_centre, tc, ta)))
    print(f"{n} episodes with a NavCam and a grasped estimate; settle() reproduces "
          f"{replayed}; grasped more than {args.threshold_mm:g} mm worse: {len(worse)} "
          f"({100 * len(worse) / max(n, 1):.1f} %)")
    if args.changed:
        print("replayed differently (grasped error, recorded -> replayed, mm):")
        for name, seed, ok, rec, again, h_rec, h_again in changed:
            print(f"{name:<10} {seed:<9} picked {str(ok):<6} 3D {rec:6.1f} -> {again:6.1f}   "
                  f"horizontal {h_rec:6.1f} -> {h_again:6.1f}")
    print("scenario   seed      picked source             NavCam along/across/height"
          "   grasped along/across/height (mm)")
    for name, seed, ok, src, a, b in worse:
        print(f"{name:<10} {seed:<9} {str(ok):<6} {src:<18} "
              f"{a[0]:6.1f} {a[1]:6.1f} {a[2]:7.1f}      {b[0]:6.1f} {b[1]:6.1f} {b[2]:7.1f}")
    if worse:
        h = sum(abs(b[2]) > max(b[0], b[1]) for *_, b in worse)
        print(f"height the largest part of the grasped error: {h} of {len(worse)}; across "
              f"the axis worse than the NavCam's: "
              f"{sum(b[1] > a[1] + args.threshold_mm for *_, a, b in worse)}")


if __name__ == "__main__":
    main()
