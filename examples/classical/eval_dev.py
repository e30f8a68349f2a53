"""Scores the classical estimator on development seeds (100000-100099 only) per scenario.

NavCam: for each true tube, the estimate nearest it (within ``--match-m``) counts as its
detection; centre error (mm) and sign-free axis error (deg) of those. Wrist: from the
nominal look pose over the first tube, with a prior at the true centre moved by 5 mm of
noise (its height included), the candidate nearest the prior within 0.12 m (as the loop
takes it). ``z90`` columns: the 90th percentile of the errors in units of the estimate's
own sigma (centre: Mahalanobis distance / sqrt(3); axis: angle / largest sigma), for
honest covariances about 1.2 (centre) and 1.6 (axis).

    MUJOCO_GL=egl PYTHONPATH=. python examples/classical/eval_dev.py --seeds 10
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parent))

SCENARIOS = ("nominal", "low_sun", "dusty", "occluded", "multi_tube", "high_mast", "mars_yard")
DEV_SEEDS = range(100000, 100100)


def _axis_err_deg(a, b) -> float:
    return float(np.degrees(np.arccos(np.clip(abs(a @ b), 0.0, 1.0))))


def _z(est, centre, axis) -> tuple[float, float]:
    d = est.centre_world - centre
    zc = float(np.sqrt(d @ np.linalg.solve(est.cov_centre + 1e-12 * np.eye(3), d) / 3))
    za = np.radians(_axis_err_deg(est.axis_world, axis)) / np.sqrt(
        max(float(np.linalg.eigvalsh(est.cov_axis)[-1]), 1e-12))
    return zc, float(za)


def evaluate(scenario: str, seeds, estimator, res, rng, match_m: float) -> dict:
    import sim
    from fetch_tasks.views import wrist_look_qs
    from perception.estimate import TubeEstimate
    from sim.scene import build_scene

    nav, wri, n_tubes, n_false = [], [], 0, 0
    for seed in seeds:
        world = build_scene(sim.load_scenario(scenario), seed)
        ests = estimator.estimate(res.observe(world, ("navcam_left", "navcam_right")))
        truths = [(t.T_world_tube_rest[:3, 3], t.T_world_tube_rest[:3, 2]) for t in world.tubes]
        n_tubes += len(truths)
        claimed = set()
        for c, a in truths:
            d = [np.linalg.norm(e.centre_world - c) for e in ests]
            if d and min(d) <= match_m:
                k = int(np.argmin(d))
                claimed.add(k)
                e = ests[k]
                nav.append((1000 * d[k], _axis_err_deg(e.axis_world, a), *_z(e, c, a)))
        n_false += len(ests) - len(claimed)
        qs = wrist_look_qs(world, np.random.default_rng(seed), 1)
        if not qs:
            continue
        world.set_arm_q(qs[0])
        c, a = truths[0]
        prior = TubeEstimate(c + rng.normal(0, 0.005, 3), a, 1.0, "prior",
                             cov_centre=0.005**2 * np.eye(3))
        cands = [e for e in estimator.estimate_near(res.observe(world, ("wrist",)), prior)
                 if np.linalg.norm(e.centre_world - prior.centre_world) <= 0.12]
        if cands:
            e = min(cands, key=lambda e: np.linalg.norm(e.centre_world - prior.centre_world))
            wri.append((1000 * np.linalg.norm(e.centre_world - c),
                        _axis_err_deg(e.axis_world, a), *_z(e, c, a)))
        else:
            wri.append(None)
    return {"n_tubes": n_tubes, "nav": np.array(nav).reshape(-1, 4), "false": n_false,
            "wrist": wri}


def _stats(rows: np.ndarray) -> str:
    if len(rows) == 0:
        return "– | – | – | – | – | –"
    m, p = np.median(rows, axis=0), np.percentile(rows, 90, axis=0)
    return f"{m[0]:.1f} | {p[0]:.1f} | {m[1]:.1f} | {p[1]:.1f} | {p[2]:.2f} | {p[3]:.2f}"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10, help="dev seeds per scenario (from 100000)")
    ap.add_argument("--scenarios", nargs="+", default=list(SCENARIOS))
    ap.add_argument("--match-m", type=float, default=0.05,
                    help="an estimate this near a true tube detects it")
    args = ap.parse_args(argv)
    if not 1 <= args.seeds <= len(DEV_SEEDS):
        ap.error("--seeds must be in [1, 100] (development seeds only)")
    from fetchbench_classical import make_estimator

    from fetch_tasks.resources import EpisodeResources

    estimator, rng = make_estimator(), np.random.default_rng(0)
    print("| scenario | NavCam det | false | centre mm med | p90 | axis deg med | p90 | z90 c | "
          "z90 a | wrist found | centre mm med | p90 | axis deg med | p90 | z90 c | z90 a |")
    print("|" + "---|" * 17)
    with EpisodeResources() as res:
        for s in args.scenarios:
            r = evaluate(s, DEV_SEEDS[:args.seeds], estimator, res, rng, args.match_m)
            w = [x for x in r["wrist"] if x is not None]
            print(f"| {s} | {len(r['nav'])}/{r['n_tubes']} | {r['false']} | "
                  f"{_stats(r['nav'])} | {len(w)}/{len(r['wrist'])} | "
                  f"{_stats(np.array(w).reshape(-1, 4))} |", flush=True)


if __name__ == "__main__":
    main()
