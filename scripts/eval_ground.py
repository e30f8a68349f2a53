"""How far the perceived ground (the NavCam stereo elevation map) is from the true terrain.

    python scripts/eval_ground.py --seed 1000000 --n 5 [--scenarios nominal,occluded,...]

For each scene: the map of :func:`fetch_tasks.ground.perceived_ground`, and over the cells
within the arm's reach (1.0-1.7 m from the shoulder) that the NavCams saw and that are
no rock, the error of the map's ground to ``world.terrain`` (scored here, outside the
planner). Prints the median and p90 per scenario and by distance band, and the share
of the reach the cameras saw.

Then the map's surface (what the arm is checked against) against the true surface (the
terrain, and each rock's hull at its top's height: an upper bound, so "missed" counts
are high), tubes left out (15 cm around each): the cells more than 20 and 50 mm too
high (false obstacles) and more than 20 mm too low (obstacles missed), within 40 cm of
the rover's footprint and within 1.8 m of the shoulder, summed over the scenes.
"""

from __future__ import annotations

import argparse

import cv2
import numpy as np

import sim
from fetch_tasks.closed_loop import NAVCAMS
from fetch_tasks.ground import perceived_ground
from fetch_tasks.resources import EpisodeResources
from sim.scene import ROVER_FOOTPRINT_M
from sim.transforms import make_T, quat_to_mat, transform_points

DEFAULT = "nominal,low_sun,dusty,occluded,multi_tube,high_mast"
BANDS = ((1.0, 1.2), (1.2, 1.45), (1.45, 1.7))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=100_000, help="first seed (default: dev)")
    p.add_argument("--n", type=int, default=5, help="scenes per scenario")
    p.add_argument("--scenarios", default=DEFAULT)
    a = p.parse_args()
    resources = EpisodeResources()
    rows = []
    all_err, all_view, all_band = [], [], {b: [] for b in BANDS}
    surface_counts = np.zeros(6, int)
    for name in a.scenarios.split(","):
        errs, seen_frac, view_errs = [], [], []
        for seed in range(a.seed, a.seed + a.n):
            world = sim.build_scene(sim.load_scenario(name), seed)
            obs = resources.observe(world, NAVCAMS)
            m = perceived_ground(world.model, world.data, world.geometry,
                                 obs.frames["navcam_left"], obs.frames["navcam_right"]).map
            X, Y = m.cell_centres()
            base = world.data.body("shoulder").xpos[:2]
            dist = np.hypot(X - base[0], Y - base[1])
            reach = (dist >= 1.0) & (dist <= 1.7)
            seen = reach & m.observed & ~m.obstacle
            e = np.abs(m.ground - world.terrain.height_at(X, Y)) * 1000
            errs.append(e[seen])
            cam = obs.frames["navcam_left"].camera
            uv, depth = cam.project(np.stack([X.ravel(), Y.ravel(), m.ground.ravel()], 1))
            in_view = ((depth > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0)
                       & (uv[:, 1] < cam.height)).reshape(X.shape)
            view_errs.append(e[reach & in_view])
            seen_frac.append(seen.sum() / reach.sum())
            surface_counts += _surface_counts(world, m)
            for lo, hi in BANDS:
                all_band[(lo, hi)].append(e[seen & (dist >= lo) & (dist < hi)])
        e = np.concatenate(errs)
        all_err.append(e)
        v = np.concatenate(view_errs)
        all_view.append(v)
        rows.append((name, np.median(e), np.percentile(e, 90), float(np.mean(seen_frac)),
                     np.median(v), np.percentile(v, 90)))
    resources.close()
    print(f"seeds {a.seed}..{a.seed + a.n - 1} per scenario\n")
    print("| scenario | seen ground: median (mm) | p90 (mm) | share of the reach seen | "
          "all the reach in view (filled too): median (mm) | p90 (mm) |\n"
          "|---|---:|---:|---:|---:|---:|")
    for name, med, p90, frac, vmed, vp90 in rows:
        print(f"| {name} | {med:.2f} | {p90:.2f} | {frac:.0%} | {vmed:.2f} | {vp90:.2f} |")
    e, v = np.concatenate(all_err), np.concatenate(all_view)
    print(f"| **all** | {np.median(e):.2f} | {np.percentile(e, 90):.2f} | | "
          f"{np.median(v):.2f} | {np.percentile(v, 90):.2f} |\n")
    print("| distance from the shoulder | median (mm) | p90 (mm) |\n|---|---:|---:|")
    for (lo, hi), es in all_band.items():
        b = np.concatenate(es)
        print(f"| {lo:.2f}-{hi:.2f} m | {np.median(b):.2f} | {np.percentile(b, 90):.2f} |")
    near, reach = surface_counts[:3], surface_counts[3:]
    print("\n| cells (all scenes) | > 20 mm too high | > 50 mm too high | > 20 mm too low |\n"
          "|---|---:|---:|---:|\n"
          f"| within 40 cm of the rover's footprint | {near[0]} | {near[1]} | {near[2]} |\n"
          f"| within 1.8 m of the shoulder | {reach[0]} | {reach[1]} | {reach[2]} |")


def _true_surface(world, X: np.ndarray, Y: np.ndarray, m) -> np.ndarray:
    """The terrain, raised to each rock's top over its hull (seen from above)."""
    z = world.terrain.height_at(X, Y).copy()
    for r in world.rocks:
        V = transform_points(make_T(quat_to_mat(r.quat), r.pos), r.vertices)
        hull = cv2.convexHull(((V[:, :2] - [m.x0, m.y0]) / m.cell_m).astype(np.float32))
        mask = np.zeros(X.shape, np.uint8)
        cv2.fillConvexPoly(mask, np.round(hull).astype(np.int32), 1)
        z = np.where(mask.astype(bool), np.maximum(z, V[:, 2].max()), z)
    return z


def _surface_counts(world, m) -> np.ndarray:
    """Cells too high by 20 / 50 mm and too low by 20 mm, near the rover then in reach."""
    X, Y = m.cell_centres()
    e = (m.surface - _true_surface(world, X, Y, m)) * 1000
    away = np.ones(X.shape, bool)
    for t in world.tubes:
        p = world.data.body(t.name).xpos
        away &= np.hypot(X - p[0], Y - p[1]) > 0.15
    _, _, x1, y1 = ROVER_FOOTPRINT_M
    shoulder = world.data.body("shoulder").xpos[:2]
    near = (X < x1 + 0.4) & (np.abs(Y) < y1 + 0.4) & away
    reach = (np.hypot(X - shoulder[0], Y - shoulder[1]) < 1.8) & away
    return np.array([np.sum(r & c) for r in (near, reach)
                     for c in (e > 20, e > 50, e < -20)])


if __name__ == "__main__":
    main()
