"""The pictures of a run: success per scenario, pose errors per stage, failure reasons.

``write_plots(out_dir, records)`` writes ``success.png``, ``failures.png`` and, for the
learned estimator, ``errors.png``; ``compare_success`` draws two runs (learned vs oracle)
side by side.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np

from fetch_tasks.metrics import wilson_interval
from fetch_tasks.records import Outcome
from perception.figures import pyplot, save_figure


def _by_scenario(records: list[Outcome]) -> dict[str, list[Outcome]]:
    out: dict[str, list[Outcome]] = {}
    for r in records:
        out.setdefault(r.scenario, []).append(r)
    return out


def compare_success(runs: dict[str, list[Outcome]], path: Path) -> None:
    """Success rate per scenario, one bar per run (e.g. learned and oracle), with 95 % CIs."""
    plt = pyplot()
    names = list(dict.fromkeys(r.scenario for rs in runs.values() for r in rs))
    fig, ax = plt.subplots(figsize=(1.3 * len(names) + 2.5, 3.6))
    success_bars(ax, runs)
    save_figure(fig, path)


def success_bars(ax, runs: dict[str, list[Outcome]]) -> None:
    """On ``ax``: success rate per scenario, one bar per run, with 95 % Wilson intervals."""
    names = list(dict.fromkeys(r.scenario for rs in runs.values() for r in rs))
    width = 0.8 / max(1, len(runs))
    for k, (label, rs) in enumerate(runs.items()):
        by = _by_scenario(rs)
        rates, lo, hi = [], [], []
        for n in names:
            s = by.get(n, [])
            ok = sum(bool(r.success) for r in s)
            a, b = wilson_interval(ok, len(s))
            p = ok / len(s) if s else 0.0
            rates.append(100 * p)
            # matplotlib refuses negative error bars; rounding can leave -1e-16 at k = n.
            lo.append(max(0.0, 100 * (p - a)))
            hi.append(max(0.0, 100 * (b - p)))
        x = np.arange(len(names)) + (k - (len(runs) - 1) / 2) * width
        ax.bar(x, rates, width, yerr=[lo, hi], capsize=3, label=label)
    ax.set_xticks(np.arange(len(names)), names, rotation=20)
    ax.set_ylabel("pick success (%)")
    ax.set_ylim(0, 105)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(loc="lower left", fontsize=8)


def failure_reasons(records: list[Outcome], path: Path) -> None:
    """Stacked bars: failures per scenario by reason."""
    plt = pyplot()
    by = _by_scenario(records)
    reasons = sorted({r.failure for r in records if not r.success})
    fig, ax = plt.subplots(figsize=(1.3 * len(by) + 2.5, 3.4))
    bottom = np.zeros(len(by))
    for reason in reasons:
        v = np.array([sum(r.failure == reason for r in rs) for rs in by.values()], float)
        ax.bar(list(by), v, bottom=bottom, label=reason)
        bottom += v
    ax.set_ylabel("failed episodes")
    ax.set_title("failure reasons" if reasons else "no failures")
    if reasons:
        ax.legend(fontsize=8)
    ax.tick_params(axis="x", rotation=20)
    save_figure(fig, path)


def stage_errors(records: list[Outcome], path: Path) -> None:
    """Histograms of position and axis error: NavCam stereo, wrist, and the estimate used."""
    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.4))
    for stage, key_p, key_a in (("NavCam", "navcam_position_error_mm", "navcam_axis_error_deg"),
                                ("wrist", "wrist_position_error_mm", "wrist_axis_error_deg"),
                                ("used", "position_error_mm", "axis_error_deg")):
        pos = [getattr(r, key_p) for r in records if getattr(r, key_p) is not None]
        ax_ = [getattr(r, key_a) for r in records if getattr(r, key_a) is not None]
        if pos:
            ax[0].hist(np.clip(pos, 0, 60), bins=np.arange(0, 62, 2), histtype="step", lw=1.5,
                       label=f"{stage} (median {np.median(pos):.1f} mm, n {len(pos)})")
        if ax_:
            ax[1].hist(np.clip(ax_, 0, 90), bins=np.arange(0, 92, 3), histtype="step", lw=1.5,
                       label=f"{stage} (median {np.median(ax_):.1f} deg)")
    ax[0].set_xlabel("position error (mm; last bin: >= 60)")
    ax[1].set_xlabel("axis error (deg; last bin: >= 90)")
    for a in ax:
        a.set_ylabel("episodes")
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=7)
    fig.suptitle("pose error of the target per stage")
    save_figure(fig, path)


def write_plots(out_dir: Path, records: list[Outcome]) -> list[Path]:
    """The run's pictures in ``out_dir``; returns their paths."""
    label = Counter(r.estimator for r in records).most_common(1)[0][0]
    paths = [out_dir / "success.png", out_dir / "failures.png"]
    compare_success({label: records}, paths[0])
    failure_reasons(records, paths[1])
    if any(r.navcam_detected is not None or r.navcam_position_error_mm is not None
           for r in records):  # a camera estimator's (a plug-in: no detections)
        paths.append(out_dir / "errors.png")
        stage_errors(records, paths[-1])
    return paths
