"""Condition sweeps: where does an estimator break? (``fetchbench sweep``)

A sweep varies scenario keys over values (``sun.elevation_deg=10,30,60``,
``dust=0,0.3,0.6``) and plays every combination, each a *cell*, on the same seeds. The
cells are paired: each is the base scenario with the keys set
(:func:`sim.scenario.override`), named after its values and drawn from the base
scenario's seed group, so seed S is the same terrain, rocks and tube layout in every
cell and the cells differ only in the varied conditions.

The episodes run on the runner of ``fetchbench run`` (:func:`fetch_tasks.runner.run_episodes`:
worker pool, streamed ``results.jsonl``, fault handling, Ctrl-C, ``--resume``); this
module plans the cells and summarises the results per cell and per factor.
"""

from __future__ import annotations

import itertools
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from fetch_tasks.episode import EstimatorConfig
from fetch_tasks.metrics import wilson_interval
from fetch_tasks.records import Outcome
from fetch_tasks.runner import EpisodeSpec, write_text_atomic
from perception.figures import pyplot, save_figure
from sim.errors import ResumeError, ScenarioError
from sim.scenario import Scenario, load_scenario, override

ALIASES = {
    "sun": "sun.elevation_deg",
    "elevation": "sun.elevation_deg",
    "dust": "tubes.dust",
    "burial": "tubes.burial",
    "occlusion": "tubes.occlusion",
    "distance": "tubes.region_x_m",
}
"""Short names for the keys sweeps vary most (``--vary dust=0,0.5``)."""

MAX_CELLS = 200
SWEEP_FILE = "sweep.json"


@dataclass(frozen=True)
class Factor:
    """One varied key: its dotted scenario key and the values of its levels (as the
    scenario takes them: a range key's level ``v`` is the range ``[v, v]``)."""

    key: str
    values: tuple

    def label(self, value) -> str:
        if isinstance(value, list | tuple) and len(value) == 2 and value[0] == value[1]:
            value = value[0]
        if isinstance(value, list | tuple):
            return ":".join(f"{v:g}" if isinstance(v, float) else str(v) for v in value)
        return f"{value:g}" if isinstance(value, float) else str(value)


def parse_vary(text: str, base: Scenario) -> Factor:
    """``KEY=V1,V2,...`` as a :class:`Factor` of ``base`` (``KEY`` dotted or an alias of
    :data:`ALIASES`; a value ``a:b`` is the range [a, b]; a plain number for a range key
    fixes it at that number).

    Raises:
        ScenarioError: no ``=``, no values, a key the scenario does not have, or a value
            it does not allow (checked on ``base``).
    """
    key, sep, rest = text.partition("=")
    key = ALIASES.get(key.strip(), key.strip())
    values_text = [v.strip() for v in rest.split(",") if v.strip()]
    if not sep or not key or not values_text:
        raise ScenarioError(f"--vary {text!r}: expected KEY=V1,V2,... (e.g. "
                            "sun.elevation_deg=10,30,60; short keys: "
                            f"{', '.join(ALIASES)})")
    current = _get(base, key, text)
    is_range = isinstance(current, list | tuple) and len(current) == 2
    values = []
    for v in values_text:
        value = _value(v)
        if is_range and not isinstance(value, list):
            value = [value, value]
        values.append(value)
    if len(set(map(json.dumps, values))) != len(values):
        raise ScenarioError(f"--vary {text!r}: a value is given twice")
    for value in values:  # a value the scenario refuses stops here, naming the key
        override(base, {key: value})
    return Factor(key, tuple(values))


def _get(base: Scenario, key: str, text: str):
    node = base.model_dump(mode="python")
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            raise ScenarioError(f"--vary {text!r}: the scenario {base.name!r} has no key "
                                f"{key!r} (`fetchbench scenarios --show {base.name}` lists "
                                "them)")
        node = node[part]
    if isinstance(node, dict):
        raise ScenarioError(f"--vary {text!r}: {key!r} is a group of keys; vary one of "
                            f"{', '.join(f'{key}.{k}' for k in node)}")
    return node


def _value(text: str):
    if ":" in text:
        return [_value(t) for t in text.split(":", 1)]
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return {"true": True, "false": False}.get(text.lower(), text)


@dataclass(frozen=True)
class Cell:
    """One combination of factor levels."""

    values: tuple
    scenario: Scenario

    @property
    def name(self) -> str:
        return self.scenario.name


@dataclass(frozen=True)
class SweepPlan:
    """A sweep: the base scenario, its factors, the episodes per cell and the estimator."""

    base: Scenario
    factors: tuple[Factor, ...]
    episodes: int
    first_seed: int
    estimator: EstimatorConfig
    workers: int = 2

    def __post_init__(self) -> None:
        if not self.factors:
            raise ScenarioError("a sweep needs at least one --vary KEY=V1,V2,...")
        keys = [f.key for f in self.factors]
        if len(set(keys)) != len(keys):
            raise ScenarioError(f"--vary: a key is varied twice ({', '.join(keys)})")
        n = int(np.prod([len(f.values) for f in self.factors]))
        if n > MAX_CELLS:
            raise ScenarioError(f"the sweep has {n} cells, more than {MAX_CELLS}; vary fewer "
                                "values or split it")

    def cells(self) -> list[Cell]:
        group = self.base.seed_group or self.base.name
        out = []
        for values in itertools.product(*(f.values for f in self.factors)):
            label = ",".join(f"{f.key}={f.label(v)}" for f, v in zip(self.factors, values,
                                                                     strict=True))
            changes = {f.key: v for f, v in zip(self.factors, values, strict=True)}
            scenario = override(self.base, {**changes, "name": f"{self.base.name}[{label}]",
                                            "seed_group": group})
            out.append(Cell(values, scenario))
        return out

    def specs(self) -> list[EpisodeSpec]:
        return [EpisodeSpec(cell.scenario, self.first_seed + i, self.estimator)
                for cell in self.cells() for i in range(self.episodes)]

    def to_json(self) -> dict:
        return {"base": self.base.source or self.base.name,
                "factors": [{"key": f.key, "values": list(f.values)} for f in self.factors],
                "episodes": self.episodes, "first_seed": self.first_seed,
                "estimator_config": asdict(self.estimator), "workers": self.workers,
                "estimator": self.estimator.label()}

    def save(self, out_dir: Path) -> None:
        write_text_atomic(out_dir / SWEEP_FILE, json.dumps(self.to_json(), indent=1) + "\n")

    @classmethod
    def load(cls, out_dir: Path) -> SweepPlan:
        path = out_dir / SWEEP_FILE
        if not path.is_file():
            raise ResumeError(f"{out_dir} holds no {SWEEP_FILE}: not a sweep's folder",
                              path=out_dir, reason="no_config")
        try:
            data = json.loads(path.read_text())
            base = load_scenario(data["base"])
            return cls(base, tuple(Factor(f["key"], tuple(f["values"]))
                                   for f in data["factors"]),
                       int(data["episodes"]), int(data["first_seed"]),
                       EstimatorConfig(**data["estimator_config"]), int(data["workers"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise ResumeError(f"{path} is damaged ({type(exc).__name__}: {exc})", path=path,
                              reason="damaged") from None


def summarise(plan: SweepPlan, records: list[Outcome]) -> dict:
    """Per cell: success with its interval, the failures and the grasped and NavCam pose
    errors (median, p90); per factor: the same pooled over the other factors' levels."""
    cells = plan.cells()
    by = {c.name: [r for r in records if r.scenario == c.name] for c in cells}
    out = {"factors": [f.key for f in plan.factors], "cells": [], "by_factor": {}}
    for cell in cells:
        out["cells"].append({"scenario": cell.name,
                             **{f.key: f.label(v) for f, v in zip(plan.factors, cell.values,
                                                                  strict=True)},
                             **_stats(by[cell.name])})
    for k, f in enumerate(plan.factors):
        rows = []
        for v in f.values:
            rs = [r for c in cells if c.values[k] == v for r in by[c.name]]
            rows.append({"value": f.label(v), **_stats(rs)})
        out["by_factor"][f.key] = rows
    return out


def _stats(rs: list[Outcome]) -> dict:
    n, k = len(rs), sum(bool(r.success) for r in rs)
    lo, hi = wilson_interval(k, n)
    failures: dict[str, int] = {}
    for r in rs:
        if not r.success:
            failures[r.failure] = failures.get(r.failure, 0) + 1

    def q(key: str, p: float):
        v = [getattr(r, key) for r in rs if getattr(r, key) is not None]
        return round(float(np.percentile(v, p)), 2) if v else None

    return {"episodes": n, "successes": k, "success_rate": round(k / n, 4) if n else None,
            "ci95": [round(lo, 4), round(hi, 4)], "failures": failures,
            "position_error_mm_median": q("position_error_mm", 50),
            "position_error_mm_p90": q("position_error_mm", 90),
            "axis_error_deg_median": q("axis_error_deg", 50),
            "navcam_position_error_mm_median": q("navcam_position_error_mm", 50),
            "navcam_position_error_mm_p90": q("navcam_position_error_mm", 90)}


def _f(v) -> str:
    return "-" if v is None else f"{v:g}"


def markdown(summary: dict) -> str:
    """The cells and the per-factor tables."""
    keys = summary["factors"]
    head = "| " + " | ".join(keys) + " | success | 95 % CI | grasped error mm (p90) | " \
        "NavCam error mm (p90) | failures |"
    lines = [head, "|" + "---|" * len(keys) + "---:|---|---:|---:|---|"]
    for c in summary["cells"]:
        lines.append("| " + " | ".join(str(c[k]) for k in keys) + " | " + _row(c) + " |")
    for key, rows in summary["by_factor"].items():
        lines += ["", f"**{key}** (pooled over the other factors)", "",
                  f"| {key} | success | 95 % CI | grasped error mm (p90) | "
                  "NavCam error mm (p90) | failures |", "|---|---:|---|---:|---:|---|"]
        lines += [f"| {r['value']} | " + _row(r) + " |" for r in rows]
    return "\n".join(lines)


def _row(s: dict) -> str:
    lo, hi = s["ci95"]
    fails = ", ".join(f"{k} {v}" for k, v in sorted(s["failures"].items())) or "-"
    return (f"{s['successes']}/{s['episodes']} | {100 * lo:.0f}-{100 * hi:.0f} % | "
            f"{_f(s['position_error_mm_median'])} ({_f(s['position_error_mm_p90'])}) | "
            f"{_f(s['navcam_position_error_mm_median'])} "
            f"({_f(s['navcam_position_error_mm_p90'])}) | {fails}")


def plot(summary: dict, out_dir: Path) -> list[Path]:
    """``sweep_<key>.png`` per factor (success with its interval and the pose errors
    against the factor's levels) and, for two factors, ``sweep_heatmap.png``."""
    plt = pyplot()
    written = []
    for key, rows in summary["by_factor"].items():
        fig, (ax, bx) = plt.subplots(1, 2, figsize=(9, 3.4))
        x = np.arange(len(rows))
        p = np.array([100 * (r["success_rate"] or 0) for r in rows])
        lo = np.array([100 * r["ci95"][0] for r in rows])
        hi = np.array([100 * r["ci95"][1] for r in rows])
        ax.errorbar(x, p, yerr=[np.maximum(p - lo, 0), np.maximum(hi - p, 0)], marker="o",
                    capsize=3)
        ax.set_xticks(x, [r["value"] for r in rows])
        ax.set_xlabel(key)
        ax.set_ylabel("pick success (%)")
        ax.set_ylim(0, 105)
        ax.grid(alpha=0.3)
        for stat, label in (("position_error_mm", "grasped"),
                            ("navcam_position_error_mm", "NavCam")):
            med = [r[f"{stat}_median"] for r in rows]
            if all(m is None for m in med):
                continue
            p90 = [r.get(f"{stat}_p90") for r in rows]
            bx.plot(x, [np.nan if m is None else m for m in med], marker="o",
                    label=f"{label} median")
            bx.plot(x, [np.nan if m is None else m for m in p90], marker="x", ls="--",
                    label=f"{label} p90")
        bx.set_xticks(x, [r["value"] for r in rows])
        bx.set_xlabel(key)
        bx.set_ylabel("position error (mm)")
        bx.grid(alpha=0.3)
        if bx.lines:
            bx.legend(fontsize=8)
        path = out_dir / f"sweep_{key.replace('.', '_')}.png"
        save_figure(fig, path)
        written.append(path)
    keys = summary["factors"]
    if len(keys) == 2:
        a_vals = [r["value"] for r in summary["by_factor"][keys[0]]]
        b_vals = [r["value"] for r in summary["by_factor"][keys[1]]]
        grid = np.full((len(a_vals), len(b_vals)), np.nan)
        for c in summary["cells"]:
            grid[a_vals.index(c[keys[0]]), b_vals.index(c[keys[1]])] = \
                100 * (c["success_rate"] or 0)
        fig, ax = plt.subplots(figsize=(1.0 * len(b_vals) + 3, 0.8 * len(a_vals) + 2))
        im = ax.imshow(grid, vmin=0, vmax=100, cmap="RdYlGn", aspect="auto")
        for i, j in itertools.product(range(len(a_vals)), range(len(b_vals))):
            ax.text(j, i, f"{grid[i, j]:.0f}", ha="center", va="center", fontsize=9)
        ax.set_xticks(range(len(b_vals)), b_vals)
        ax.set_yticks(range(len(a_vals)), a_vals)
        ax.set_xlabel(keys[1])
        ax.set_ylabel(keys[0])
        fig.colorbar(im, ax=ax, label="pick success (%)")
        path = out_dir / "sweep_heatmap.png"
        save_figure(fig, path)
        written.append(path)
    return written


def write_summary(plan: SweepPlan, records: list[Outcome], out_dir: Path) -> dict:
    """``sweep_summary.json`` and ``sweep.md`` (the plots are the caller's, after)."""
    summary = summarise(plan, records)
    write_text_atomic(out_dir / "sweep_summary.json", json.dumps(
        {"plan": plan.to_json(), **summary}, indent=1) + "\n")
    write_text_atomic(out_dir / "sweep.md", f"# fetchbench sweep: {plan.base.name}, "
                      f"{plan.estimator.label()}, {plan.episodes} episodes per cell from seed "
                      f"{plan.first_seed}\n\n{markdown(summary)}\n")
    return summary
