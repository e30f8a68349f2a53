"""A leaderboard of finished runs on the seeds they share: ``fetchbench compare``.

Every figure is computed on the episodes (scenario, seed) that all the runs played, so
that the runs are compared on the same scenes:

- success per scenario and overall, with 95 % Wilson intervals;
- paired differences for every two runs: the episodes one won and the other lost, and
  the exact McNemar test on them (a two-sided binomial test of the discordant pairs);
- pose errors per stage (the NavCam estimate, the wrist estimate the looks settled on,
  the grasped estimate): medians and 90th percentiles; axis errors are sign-free (the
  grasp is symmetric about the jaws);
- time per estimate: the NavCam stage and each wrist look (medians).
"""

from __future__ import annotations

import itertools
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fetch_tasks.metrics import wilson_interval
from fetch_tasks.plots import success_bars
from fetch_tasks.records import Outcome
from fetch_tasks.runner import read_results, write_text_atomic
from perception.figures import pyplot, save_figure
from sim.errors import FetchbenchError


class CompareError(FetchbenchError):
    """Runs that cannot be compared.

    Attributes:
        path: the run folder at fault (None when the runs together are).
        reason: ``"no_results"`` (no readable ``results.jsonl``), ``"empty"``,
            ``"mixed"`` (one folder holds several estimators) or ``"no_shared"`` (the runs
            have no episode in common).
    """

    def __init__(self, message: str, *, path: Path | None = None, reason: str = "") -> None:
        super().__init__(message)
        self.path, self.reason = path, reason


@dataclass(frozen=True)
class Run:
    """One run's records and the name it goes by in the tables."""

    label: str
    path: Path
    records: tuple[Outcome, ...]


def load_runs(paths: list[Path]) -> list[Run]:
    """The runs in ``paths`` (folders of ``fetchbench run``); two runs of one estimator
    are told apart by their folder names."""
    loaded = []
    for path in paths:
        results = Path(path) / "results.jsonl"
        if not results.is_file():
            raise CompareError(f"{path}: no results.jsonl (give the folder of a "
                               "`fetchbench run`)", path=path, reason="no_results")
        records, _ = read_results(results)
        if not records:
            raise CompareError(f"{results} holds no episodes", path=path, reason="empty")
        labels = sorted({r.estimator for r in records})
        if len(labels) > 1:
            raise CompareError(f"{results} holds episodes of several estimators "
                               f"({', '.join(labels)})", path=path, reason="mixed")
        loaded.append((labels[0], Path(path), records))
    counts: dict[str, int] = {}
    for label, _, _ in loaded:
        counts[label] = counts.get(label, 0) + 1
    return [Run(f"{label} ({path.name})" if counts[label] > 1 else label, path, tuple(records))
            for label, path, records in loaded]


def _key(r: Outcome) -> tuple[str, int]:
    return (r.scenario, int(r.seed))


def shared_episodes(runs: list[Run]) -> list[tuple[str, int]]:
    """The (scenario, seed) every run played, in the first run's order."""
    common = set.intersection(*({_key(r) for r in run.records} for run in runs))
    if not common:
        raise CompareError("the runs share no episode (scenario and seed): compare runs "
                           "made with the same --suite/--scenario, --seed and --episodes",
                           reason="no_shared")
    return [k for k in dict.fromkeys(_key(r) for r in runs[0].records) if k in common]


def mcnemar_p(b: int, c: int) -> float:
    """Exact two-sided McNemar p-value for ``b`` and ``c`` discordant pairs."""
    if b + c == 0:
        return 1.0
    from scipy.stats import binomtest  # local: scipy.stats takes seconds to import

    return float(binomtest(min(b, c), b + c, 0.5).pvalue)


def _stat(values: list[float]) -> dict:
    v = [float(x) for x in values if x is not None]
    return {"median": round(float(np.median(v)), 2) if v else None,
            "p90": round(float(np.percentile(v, 90)), 2) if v else None, "n": len(v)}


STAGES = {"navcam": ("navcam_position_error_mm", "navcam_axis_error_deg"),
          "wrist": ("wrist_position_error_mm", "wrist_axis_error_deg"),
          "grasped": ("position_error_mm", "axis_error_deg")}


def _sign_free(deg: float | None) -> float | None:
    return None if deg is None else min(float(deg), 180.0 - float(deg))


def _per_look_s(r: Outcome) -> float | None:
    looks = r.wrist_looks or 0
    t = (r.timings or {}).get("wrist_perception_s")
    return t / looks if looks and t is not None else None


def leaderboard(runs: list[Run]) -> dict:
    """The comparison (plain data: what ``compare.json`` holds)."""
    keys = shared_episodes(runs)
    scenarios = list(dict.fromkeys(s for s, _ in keys))
    by_run = {run.label: {_key(r): r for r in run.records} for run in runs}
    out: dict = {"runs": [{"label": run.label, "path": str(run.path),
                           "episodes": len(run.records)} for run in runs],
                 "shared_episodes": len(keys), "scenarios": scenarios,
                 "success": {}, "paired": [], "stages": {}, "time_s": {}}
    for run in runs:
        recs = by_run[run.label]
        rows = {}
        for name in [*scenarios, "all"]:
            ks = [k for k in keys if name in ("all", k[0])]
            ok = sum(bool(recs[k].success) for k in ks)
            lo, hi = wilson_interval(ok, len(ks))
            rows[name] = {"successes": ok, "episodes": len(ks),
                          "rate": round(ok / len(ks), 4), "ci95": [round(lo, 4), round(hi, 4)]}
        out["success"][run.label] = rows
        shared = [recs[k] for k in keys]
        out["stages"][run.label] = {
            stage: {"position_mm": _stat([getattr(r, p) for r in shared]),
                    "axis_deg": _stat([_sign_free(getattr(r, a)) for r in shared])}
            for stage, (p, a) in STAGES.items()}
        t = [(r.timings or {}) for r in shared]
        out["time_s"][run.label] = {
            "navcam": _stat([x.get("navcam_perception_s", x.get("estimate_s")) for x in t]),
            "wrist_look": _stat([_per_look_s(r) for r in shared]),
            "episode": _stat([x.get("total_s") for x in t])}
    for a, b in itertools.combinations(runs, 2):
        ra, rb = by_run[a.label], by_run[b.label]
        a_only = [k for k in keys if ra[k].success and not rb[k].success]
        b_only = [k for k in keys if rb[k].success and not ra[k].success]
        out["paired"].append({
            "a": a.label, "b": b.label, "a_only": len(a_only), "b_only": len(b_only),
            "difference_points": round(100 * (len(a_only) - len(b_only)) / len(keys), 2),
            "mcnemar_p": float(f"{mcnemar_p(len(a_only), len(b_only)):.3g}"),
            "a_only_episodes": [f"{s}:{n}" for s, n in a_only],
            "b_only_episodes": [f"{s}:{n}" for s, n in b_only]})
    return out


def _f(v) -> str:
    return "-" if v is None else f"{v:g}"


def _p(p: float) -> str:
    return "< 0.0001" if p < 1e-4 else f"{p:.2g}"


def markdown(board: dict) -> str:
    """The leaderboard as markdown tables (what the terminal prints, and ``compare.md``)."""
    labels = [r["label"] for r in board["runs"]]
    lines = [f"{board['shared_episodes']} shared episodes (scenario, seed) of "
             f"{len(labels)} runs.", "", "**Success** (95 % Wilson interval)", "",
             "| scenario | " + " | ".join(labels) + " |",
             "|---|" + "---:|" * len(labels)]
    for name in [*board["scenarios"], "all"]:
        cells = []
        for label in labels:
            s = board["success"][label][name]
            lo, hi = s["ci95"]
            cells.append(f"{s['successes']}/{s['episodes']} ({100 * s['rate']:.0f} %, "
                         f"{100 * lo:.0f}-{100 * hi:.0f})")
        lines.append(f"| {'**all**' if name == 'all' else name} | " + " | ".join(cells) + " |")
    if board["paired"]:
        lines += ["", "**Paired, on the shared episodes** (exact McNemar test)", "",
                  "| A | B | won by A only | won by B only | A - B (points) | p |",
                  "|---|---|---:|---:|---:|---:|"]
        for p in board["paired"]:
            lines.append(f"| {p['a']} | {p['b']} | {p['a_only']} | {p['b_only']} | "
                         f"{p['difference_points']:+g} | {_p(p['mcnemar_p'])} |")
    lines += ["", "**Pose error per stage**, median / p90 (mm, deg; axes sign-free), and "
              "time per estimate (median s)", "",
              "| estimator | NavCam | wrist (settled) | grasped | NavCam time | wrist look "
              "time |", "|---|---:|---:|---:|---:|---:|"]
    for label in labels:
        st, t = board["stages"][label], board["time_s"][label]
        cells = [f"{_f(st[s]['position_mm']['median'])} / {_f(st[s]['axis_deg']['median'])}"
                 f" ({_f(st[s]['position_mm']['p90'])} / {_f(st[s]['axis_deg']['p90'])})"
                 if st[s]["position_mm"]["n"] else "-" for s in STAGES]
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {_f(t['navcam']['median'])} | "
                     f"{_f(t['wrist_look']['median'])} |")
    return "\n".join(lines)


def plot(board: dict, runs: list[Run], path: Path) -> None:
    """Success per scenario with intervals (left) and the grasped position error's
    distribution per run (right), on the shared episodes."""
    from matplotlib.ticker import NullFormatter, ScalarFormatter  # local: matplotlib is slow

    plt = pyplot()
    labels = [r["label"] for r in board["runs"]]
    names = board["scenarios"]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(1.2 * len(names) + 7.5, 3.8),
                                 gridspec_kw={"width_ratios": [max(2, len(names)), 2]})
    shared = set(shared_episodes(runs))
    by_run = {run.label: [r for r in run.records if _key(r) in shared] for run in runs}
    success_bars(ax, by_run)
    data = [[r.position_error_mm for r in rs if r.position_error_mm is not None]
            for rs in by_run.values()]
    bx.boxplot([d if d else [np.nan] for d in data], whis=(10, 90), showfliers=False)
    bx.set_xticks(np.arange(1, len(labels) + 1), labels, rotation=20, fontsize=8)
    bx.set_yscale("symlog", linthresh=1.0)  # the oracle's errors are 0
    bx.set_ylim(bottom=0)
    bx.yaxis.set_major_formatter(ScalarFormatter())
    bx.yaxis.set_minor_formatter(NullFormatter())
    bx.set_ylabel("grasped position error (mm)")
    bx.set_title("box: quartiles, whiskers: p10-p90", fontsize=8)
    bx.grid(axis="y", alpha=0.3)
    save_figure(fig, path)


def write(board: dict, runs: list[Run], out_dir: Path) -> list[Path]:
    """``compare.json`` and ``compare.md`` (first: they must not be lost), then
    ``compare.png``; returns what was written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for name, text in (("compare.json", json.dumps(board, indent=1)),
                       ("compare.md", markdown(board) + "\n")):
        write_text_atomic(out_dir / name, text)
        written.append(out_dir / name)
    return written
