"""The grasp tolerance map: pick success against oracle position and axis error.

For each error direction ('across' the tube, the way the jaws close, and
'along' it), position error (mm) and axis error (deg) are swept on a grid;
each cell runs the same seeds, so cells differ only in the error. A world is
built once per seed and reset between attempts (a reset world behaves exactly
like a freshly built one).
"""

from __future__ import annotations

import csv
import json
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

import numpy as np
from tqdm import tqdm

from fetch_tasks.episode import EstimatorConfig, run_episode
from fetch_tasks.runner import wilson_interval
from sim.scenario import Scenario
from sim.scene import build_scene


@dataclass(frozen=True)
class ToleranceGrid:
    position_mm: tuple[float, ...] = (0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 40.0)
    axis_deg: tuple[float, ...] = (0.0, 5.0, 10.0, 15.0, 20.0, 30.0, 40.0)
    directions: tuple[str, ...] = ("across", "along")


def _seed_task(scenario: Scenario, seed: int, grid: ToleranceGrid) -> list[dict]:
    os.environ.setdefault("MUJOCO_GL", "egl")
    world = build_scene(scenario, seed)
    rows = []
    for direction in grid.directions:
        for pos in grid.position_mm:
            for ax in grid.axis_deg:
                cfg = EstimatorConfig("oracle", pos, ax, direction)
                o = run_episode(scenario, seed, cfg, world=world)
                rows.append({"direction": direction, "position_mm": pos, "axis_deg": ax,
                             "seed": seed, "success": o.success, "failure": o.failure})
    return rows


def sweep(scenario: Scenario, seeds: list[int], grid: ToleranceGrid, *, workers: int = 1,
          progress: bool = True) -> list[dict]:
    """Every (direction, position error, axis error, seed) attempt as a row."""
    rows: list[dict] = []
    bar = tqdm(total=len(seeds), desc="seeds", unit="seed", disable=not progress)
    if workers <= 1:
        for s in seeds:
            rows += _seed_task(scenario, s, grid)
            bar.update(1)
    else:
        with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
            futs = [pool.submit(_seed_task, scenario, s, grid) for s in seeds]
            for fut in as_completed(futs):
                rows += fut.result()
                bar.update(1)
    bar.close()
    return sorted(rows, key=lambda r: (r["direction"], r["position_mm"], r["axis_deg"],
                                       r["seed"]))


def cells(rows: list[dict]) -> list[dict]:
    """Success rate (with a 95 % interval) per (direction, position, axis) cell."""
    by: dict[tuple, list[bool]] = {}
    for r in rows:
        by.setdefault((r["direction"], r["position_mm"], r["axis_deg"]), []).append(r["success"])
    out = []
    for (d, p, a), ok in sorted(by.items()):
        lo, hi = wilson_interval(sum(ok), len(ok))
        out.append({"direction": d, "position_mm": p, "axis_deg": a, "episodes": len(ok),
                    "successes": sum(ok), "success_rate": round(sum(ok) / len(ok), 4),
                    "ci95_low": round(lo, 4), "ci95_high": round(hi, 4)})
    return out


def write_outputs(out_dir: Path, rows: list[dict], grid: ToleranceGrid, meta: dict) -> list[Path]:
    """tolerance.csv (cells), attempts.jsonl (every attempt), tolerance.png (heatmaps)."""
    table = cells(rows)
    csv_path = out_dir / "tolerance.csv"
    with open(csv_path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(table[0]))
        w.writeheader()
        w.writerows(table)
    with open(out_dir / "attempts.jsonl", "w") as f:
        for r in rows:
            f.write(json.dumps(r) + "\n")
    (out_dir / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")
    png = out_dir / "tolerance.png"
    plot(table, grid, png, title=meta.get("title", ""))
    return [csv_path, out_dir / "attempts.jsonl", png, out_dir / "meta.json"]


def plot(table: list[dict], grid: ToleranceGrid, path: Path, title: str = "") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(grid.directions), figsize=(6.0 * len(grid.directions), 4.6),
                             squeeze=False)
    for ax_plot, direction in zip(axes[0], grid.directions, strict=True):
        M = np.full((len(grid.axis_deg), len(grid.position_mm)), np.nan)
        n = 0
        for c in table:
            if c["direction"] != direction:
                continue
            i = grid.axis_deg.index(c["axis_deg"])
            j = grid.position_mm.index(c["position_mm"])
            M[i, j] = 100 * c["success_rate"]
            n = c["episodes"]
        im = ax_plot.imshow(M, origin="lower", cmap="RdYlGn", vmin=0, vmax=100, aspect="auto")
        for i in range(M.shape[0]):
            for j in range(M.shape[1]):
                if np.isfinite(M[i, j]):
                    ax_plot.text(j, i, f"{M[i, j]:.0f}", ha="center", va="center", fontsize=9)
        ax_plot.set_xticks(range(len(grid.position_mm)), [f"{p:g}" for p in grid.position_mm])
        ax_plot.set_yticks(range(len(grid.axis_deg)), [f"{a:g}" for a in grid.axis_deg])
        ax_plot.set_xlabel(f"position error {direction} the tube (mm)")
        ax_plot.set_ylabel("axis error, yaw (deg)")
        ax_plot.set_title(f"centre error {direction} the tube\n({n} episodes per cell)",
                          fontsize=10)
    fig.colorbar(im, ax=axes[0].tolist(), label="pick success (%)")
    if title:
        fig.suptitle(title, y=1.04)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
