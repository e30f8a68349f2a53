"""The grasp tolerance map: pick success against oracle position and axis error.

For each horizontal error direction ('across' the tube, the way the jaws close,
and 'along' it), position error (mm) and axis error (deg) are swept on a grid.
The z row sweeps the height error ('up': the estimated centre above the true
one, 'down': below it), by default with no axis error. Each cell runs the same
seeds, so cells differ only in the error. The attempts run on the runner of
``fetchbench run`` (:class:`TolerancePlan`); a world is built once per seed and worker
and reset between attempts (a reset world behaves exactly like a freshly built one).
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from fetch_tasks.episode import EstimatorConfig
from fetch_tasks.metrics import wilson_interval
from fetch_tasks.oracle import VERTICAL_DIRECTIONS
from fetch_tasks.records import Outcome
from fetch_tasks.runner import EpisodeSpec, write_text_atomic
from sim.errors import ResumeError
from sim.scenario import Scenario

HORIZONTAL_DIRECTIONS = ("across", "along")
DIRECTIONS = HORIZONTAL_DIRECTIONS + VERTICAL_DIRECTIONS  # the map's ('random' is not)
PLAN_FILE = "tolerance.json"


@dataclass(frozen=True)
class ToleranceGrid:
    """The cells of the map.

    Attributes:
        position_mm: centre errors of the horizontal directions ('across', 'along').
        axis_deg: axis errors swept against ``position_mm``.
        directions: the directions swept, from :data:`DIRECTIONS`.
        height_mm: centre errors of the vertical directions ('up', 'down').
        height_axis_deg: axis errors swept against ``height_mm``; only 0 by default,
            which keeps the z row at 14 attempts a seed against the heat maps' 112.
    """

    position_mm: tuple[float, ...] = (0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 40.0)
    axis_deg: tuple[float, ...] = (0.0, 5.0, 10.0, 15.0, 20.0, 30.0, 40.0)
    directions: tuple[str, ...] = DIRECTIONS
    height_mm: tuple[float, ...] = (0.0, 2.0, 5.0, 10.0, 15.0, 20.0, 30.0)
    height_axis_deg: tuple[float, ...] = (0.0,)

    def __post_init__(self) -> None:
        unknown = [d for d in self.directions if d not in DIRECTIONS]
        if unknown or not self.directions or len(set(self.directions)) != len(self.directions):
            raise ValueError(f"tolerance directions {self.directions!r}: give each at most "
                             f"once, at least one; allowed: {', '.join(DIRECTIONS)}")

    def errors(self, direction: str) -> list[tuple[float, float]]:
        """The (position error mm, axis error deg) cells of one direction."""
        if direction in VERTICAL_DIRECTIONS:
            return [(p, a) for p in self.height_mm for a in self.height_axis_deg]
        return [(p, a) for p in self.position_mm for a in self.axis_deg]


@dataclass(frozen=True)
class TolerancePlan:
    """A tolerance map: every cell of ``grid`` on seeds ``first_seed ..`` of ``scenario``.

    The attempts run on the runner of ``fetchbench run``
    (:func:`fetch_tasks.runner.run_episodes`: worker pool or Ray, streamed
    ``results.jsonl``, an attempt that raises becomes an error record, Ctrl-C,
    ``--resume``), seed-major, each attempt on the world its worker built for the seed
    (reset between attempts: ``EpisodeSpec.reuse_world``), so a seed's scene is built
    once per worker, not once per cell.
    """

    scenario: Scenario
    grid: ToleranceGrid
    episodes: int
    first_seed: int
    workers: int = 1

    def attempts(self) -> list[tuple[int, str, float, float]]:
        """(seed, direction, position error, axis error) of each attempt, in run order."""
        return [(self.first_seed + i, d, pos, ax) for i in range(self.episodes)
                for d in self.grid.directions for pos, ax in self.grid.errors(d)]

    def specs(self) -> list[EpisodeSpec]:
        return [EpisodeSpec(self.scenario, seed, EstimatorConfig("oracle", pos, ax, d),
                            reuse_world=True) for seed, d, pos, ax in self.attempts()]

    def to_json(self) -> dict:
        return {"scenario": self.scenario.name, "scenario_file": self.scenario.source,
                "scenario_config": self.scenario.model_dump(mode="json"),
                "grid": asdict(self.grid), "episodes": self.episodes,
                "first_seed": self.first_seed, "workers": self.workers}

    def save(self, out_dir: Path) -> None:
        write_text_atomic(out_dir / PLAN_FILE, json.dumps(self.to_json(), indent=1) + "\n")

    @classmethod
    def load(cls, out_dir: Path) -> TolerancePlan:
        """Reads ``out_dir/tolerance.json``.

        Raises:
            ResumeError: no such file (``"no_config"``) or a damaged one (``"damaged"``).
        """
        path = out_dir / PLAN_FILE
        if not path.is_file():
            raise ResumeError(f"{out_dir} holds no {PLAN_FILE}: not the folder of a "
                              "`fetchbench tolerance` (or one from before --resume)",
                              path=out_dir, reason="no_config")
        try:
            data = json.loads(path.read_text())
            grid = ToleranceGrid(**{k: tuple(v) for k, v in data["grid"].items()})
            return cls(Scenario.model_validate(data["scenario_config"]), grid,
                       int(data["episodes"]), int(data["first_seed"]), int(data["workers"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise ResumeError(f"{path} is damaged ({type(exc).__name__}: {exc})", path=path,
                              reason="damaged") from None


def rows(plan: TolerancePlan, records: dict[int, Outcome]) -> list[dict]:
    """The attempts finished (``records``: spec index -> record) as rows, sorted by cell.

    For 'up' and 'down' the row's ``position_mm`` is the height error. An attempt that
    raised keeps ``failure`` "error" (its record holds the message).
    """
    attempts = plan.attempts()
    out = [{"direction": d, "position_mm": pos, "axis_deg": ax, "seed": seed,
            "success": bool(records[i].success), "failure": records[i].failure}
           for i, (seed, d, pos, ax) in enumerate(attempts) if i in records]
    return sorted(out, key=lambda r: (r["direction"], r["position_mm"], r["axis_deg"],
                                      r["seed"]))


def cells(rows: list[dict]) -> list[dict]:
    """Success rate (with a 95 % interval) per (direction, position, axis) cell, over its
    attempts that played to the end (``errors``: those that raised, left out of the rate)."""
    by: dict[tuple, list[dict]] = {}
    for r in rows:
        by.setdefault((r["direction"], r["position_mm"], r["axis_deg"]), []).append(r)
    out = []
    for (d, p, a), rs in sorted(by.items()):
        ok = [r["success"] for r in rs if r["failure"] != "error"]
        lo, hi = wilson_interval(sum(ok), len(ok))
        out.append({"direction": d, "position_mm": p, "axis_deg": a, "episodes": len(ok),
                    "successes": sum(ok),
                    "success_rate": round(sum(ok) / len(ok), 4) if ok else None,
                    "ci95_low": round(lo, 4), "ci95_high": round(hi, 4),
                    "errors": len(rs) - len(ok)})
    return out


def plot_title(plan: TolerancePlan) -> str:
    last = plan.first_seed + plan.episodes - 1
    return f"{plan.scenario.name}: pick success vs oracle error (seeds {plan.first_seed}-{last})"


def write_tables(out_dir: Path, plan: TolerancePlan, records: dict[int, Outcome]
                 ) -> list[dict]:
    """tolerance.csv (the cells) and attempts.jsonl (every finished attempt), written
    atomically; returns the cells. The plot (:func:`plot`) is the caller's, after."""
    attempts = rows(plan, records)
    table = cells(attempts)
    text = io.StringIO()
    if table:
        w = csv.DictWriter(text, fieldnames=list(table[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(table)
    write_text_atomic(out_dir / "tolerance.csv", text.getvalue())
    write_text_atomic(out_dir / "attempts.jsonl",
                      "".join(json.dumps(r) + "\n" for r in attempts))
    return table


def plot(table: list[dict], grid: ToleranceGrid, path: Path, title: str = "") -> None:
    """A heat map per horizontal direction, then the z row: success against height error."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    horizontal = [d for d in grid.directions if d not in VERTICAL_DIRECTIONS]
    vertical = [d for d in grid.directions if d in VERTICAL_DIRECTIONS]
    widths = [6.0] * len(horizontal) + [5.0] * bool(vertical)
    fig, axes = plt.subplots(1, len(widths), figsize=(sum(widths), 4.6), squeeze=False,
                             gridspec_kw={"width_ratios": widths})
    heat_axes = list(axes[0][:len(horizontal)])
    for ax_plot, direction in zip(heat_axes, horizontal, strict=True):
        im = _heat_map(ax_plot, [c for c in table if c["direction"] == direction], grid,
                       direction)
    if heat_axes:
        fig.colorbar(im, ax=heat_axes, label="pick success (%)")
    if vertical:
        _z_row(axes[0][-1], [c for c in table if c["direction"] in vertical], grid, vertical)
    if title:
        fig.suptitle(title, y=1.04)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)


def _heat_map(ax_plot, table: list[dict], grid: ToleranceGrid, direction: str):
    M = np.full((len(grid.axis_deg), len(grid.position_mm)), np.nan)
    n = 0
    for c in table:
        if c["success_rate"] is None:  # every attempt of the cell raised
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
    return im


def _z_row(ax_plot, table: list[dict], grid: ToleranceGrid, vertical: list[str]) -> None:
    """Success (95 % interval) against height error, a line per direction and axis error."""
    n = 0
    many_axes = len(grid.height_axis_deg) > 1
    for k, direction in enumerate(vertical):
        for m, ax_deg in enumerate(grid.height_axis_deg):
            line = sorted((c for c in table if c["direction"] == direction
                           and c["axis_deg"] == ax_deg and c["success_rate"] is not None),
                          key=lambda c: c["position_mm"])
            if not line:
                continue
            x = np.array([c["position_mm"] for c in line])
            # a small sideways offset keeps equal up and down intervals apart
            x = x + (k - (len(vertical) - 1) / 2) * 0.4
            y = np.array([100 * c["success_rate"] for c in line])
            err = np.array([[100 * (c["success_rate"] - c["ci95_low"]) for c in line],
                            [100 * (c["ci95_high"] - c["success_rate"]) for c in line]])
            label = f"{direction} ({'above' if direction == 'up' else 'below'} the truth)"
            if many_axes:
                label += f", {ax_deg:g}° yaw"
            ax_plot.errorbar(x, y, yerr=err, marker="o^"[k % 2], capsize=3,
                             label=label, linestyle="-" if m == 0 else ":")
            n = line[0]["episodes"]
    ax_plot.set_xticks(grid.height_mm, [f"{h:g}" for h in grid.height_mm])
    ax_plot.set_ylim(-5, 105)
    ax_plot.set_xlabel("height error of the centre (mm)")
    ax_plot.set_ylabel("pick success (%), 95 % interval")
    yaw = "" if many_axes else f", axis error {grid.height_axis_deg[0]:g}°"
    ax_plot.set_title(f"z row: centre too high or too low\n({n} episodes per point{yaw})",
                      fontsize=10)
    ax_plot.grid(alpha=0.3)
    ax_plot.legend(fontsize=8, loc="best")
