"""The NavCam estimate of each scene's first tube with and without ``one_end_stereo``.

    python scripts/navcam_one_end.py FIRST_SEED N SCENARIO[,SCENARIO...]

For development seeds only (it tuned ``perception.two_stage.one_end_stereo``; see
``docs/closed_loop/one_end_stereo.md``). Each scene is built at its start state, the
NavCam pair rendered once and estimated twice: with the step and with it switched off.
The estimate nearest the first tube is scored against the truth (scoring only): its
centre's error, the part of it along the true axis, and whether its axis points the
wrong way. Prints one line per scene, then medians and p90s per scenario.
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

import perception.two_stage as two_stage  # noqa: E402
import sim  # noqa: E402
from fetch_tasks.resources import EpisodeResources  # noqa: E402
from perception.pose import is_flipped  # noqa: E402
from perception.two_stage import TwoStageConfig  # noqa: E402


def _score(estimates, T_true: np.ndarray) -> tuple[float, float, bool, str] | None:
    if not estimates:
        return None
    est = min(estimates, key=lambda e: np.linalg.norm(e.centre_world - T_true[:3, 3]))
    d_mm = (est.centre_world - T_true[:3, 3]) * 1000
    refined = getattr(est.extras, "refined", "")
    return (float(np.linalg.norm(d_mm)), float(abs(d_mm @ T_true[:3, 2])),
            is_flipped(est.axis_world, T_true[:3, 2]), refined)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("first_seed", type=int)
    ap.add_argument("n", type=int)
    ap.add_argument("scenarios", help="comma-separated scenario names")
    args = ap.parse_args()
    step = two_stage.one_end_stereo
    rows = []
    with EpisodeResources() as res:
        estimator = res.estimator(TwoStageConfig())
        for name in args.scenarios.split(","):
            scenario = sim.load_scenario(name)
            for seed in range(args.first_seed, args.first_seed + args.n):
                world = res.world(scenario, seed)
                obs = res.observe(world, ("navcam_left", "navcam_right"))
                out = {}
                try:
                    two_stage.one_end_stereo = lambda *a, **k: None
                    out["without"] = _score(estimator.estimate(obs), world.tube_pose(0))
                finally:
                    two_stage.one_end_stereo = step
                out["with"] = _score(estimator.estimate(obs), world.tube_pose(0))
                rows.append((name, seed, out))
                cells = [("-" if v is None else f"{v[0]:6.1f} mm (along {v[1]:5.1f})"
                          f"{' flipped' if v[2] else ''} {v[3]}") for v in out.values()]
                print(f"{name:10s} {seed}  without: {cells[0]}  with: {cells[1]}", flush=True)
    for name in [*args.scenarios.split(","), "all"]:
        sel = [r for r in rows if name in (r[0], "all") and None not in r[2].values()]
        for side in ("without", "with"):
            e = np.array([r[2][side][0] for r in sel])
            flips = sum(r[2][side][2] for r in sel)
            if len(e):
                print(f"{name:10s} {side:7s} n {len(e):3d}  median {np.median(e):6.1f} mm  "
                      f"p90 {np.percentile(e, 90):6.1f} mm  flipped {flips}")


if __name__ == "__main__":
    main()
