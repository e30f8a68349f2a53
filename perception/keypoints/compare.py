"""Side-by-side comparison of keypoint models on one held-out set: a table and a Fig. 7.

The figure follows the paper's Fig. 7: per model, the input crop, the true and
predicted mask, the true and predicted maps of one keypoint, and the decoded
keypoints (truth as green circles, predictions as red crosses).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from perception.keypoints.data import CropSet
from perception.keypoints.encodings import encode, to_display
from perception.keypoints.evaluate import evaluate
from perception.keypoints.model import KeypointModel

TABLE_COLUMNS = (
    ("all", "keypoint_error_px_median", "kp err px (median)", "{:.2f}"),
    ("all", "pck_2px", "PCK@2px", "{:.2f}"),
    ("wrist", "position_error_mm_median", "wrist pos mm", "{:.1f}"),
    ("wrist", "axis_error_deg_median", "wrist axis deg", "{:.2f}"),
    ("wrist", "flip_rate", "wrist flips", "{:.3f}"),
    ("navcam", "position_error_mm_median", "NavCam stereo pos mm", "{:.1f}"),
    ("navcam", "axis_error_deg_median", "NavCam stereo axis deg", "{:.2f}"),
    ("navcam_mono", "position_error_mm_median", "NavCam mono pos mm", "{:.1f}"),
    ("all", "add_s_mm_median", "ADD-S mm", "{:.1f}"),
)


def compare(models: list[KeypointModel], crops: CropSet, out_dir: Path, *,
            progress: bool = True, figure_samples: tuple[int, ...] | None = None) -> list[dict]:
    """Evaluates every model on ``crops``; writes reports, a table and the figure."""
    out_dir.mkdir(parents=True, exist_ok=True)
    reports = []
    names = report_names([(m.config.representation, m.config.scheme, m.path) for m in models])
    for model, name in zip(models, names, strict=True):
        rep = evaluate(model, crops, progress=progress)
        rep["weights"] = None if model.path is None else str(model.path)  # JSON null
        (out_dir / f"eval_{name}.json").write_text(json.dumps(rep, indent=1))
        reports.append(rep)
    (out_dir / "comparison.md").write_text(table_markdown(reports))
    idx = figure_samples or _pick_samples(crops)
    figure(models, crops, list(idx), out_dir / "fig7_comparison.png")
    return reports


def report_names(models: list[tuple[str, str, Path | None]]) -> list[str]:
    """Each model's report name, ``REPR-SCHEME`` from (representation, scheme, checkpoint
    path); where two models share it, the checkpoint's file stem is added, so that no
    report overwrites another's (the shipped weights next to a retrained heatmap)."""
    bases = [f"{r}-{s}" for r, s, _ in models]
    names = []
    for k, (base, (_, _, path)) in enumerate(zip(bases, models, strict=True)):
        shared = bases.count(base) > 1
        names.append(f"{base}-{path.stem if path else k}" if shared else base)
    if len(set(names)) < len(names):  # the same stem twice: number them
        names = [f"{n}-{k}" for k, n in enumerate(names)]
    return names


def table_markdown(reports: list[dict]) -> str:
    head = ("| representation | scheme | weights | " + " | ".join(c[2] for c in TABLE_COLUMNS)
            + " |")
    sep = "|" + "---|" * (3 + len(TABLE_COLUMNS))
    rows = [head, sep]
    for rep in reports:
        weights = Path(rep["weights"]).name if rep.get("weights") not in (None, "None") else "-"
        cells = [rep["model"]["representation"], rep["model"]["scheme"], weights]
        for group, key, _, fmt in TABLE_COLUMNS:
            m = rep["all"] if group == "all" else rep["by_camera"].get(group, {})
            v = m.get(key)
            cells.append("-" if v is None else fmt.format(v))
        rows.append("| " + " | ".join(cells) + " |")
    return "\n".join(rows) + "\n"


def _pick_samples(crops: CropSet) -> tuple[int, int]:
    a = crops.arrays
    wrist = np.flatnonzero((a["camera"] == 2) & (a["jitter"] == 0))
    nav = np.flatnonzero((a["camera"] == 0) & (a["jitter"] == 0))
    return (int(wrist[len(wrist) // 2]) if len(wrist) else 0,
            int(nav[len(nav) // 3]) if len(nav) else 0)


def figure(models: list[KeypointModel], crops: CropSet, idx: list[int], path: Path,
           keypoint: int = 0) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    a = crops.arrays
    rows = [(m, i) for i in idx for m in models]
    cols = ("input", "mask (truth)", "mask (pred.)", "map (truth)", "map (pred.)", "keypoints")
    fig, axes = plt.subplots(len(rows), len(cols), figsize=(1.7 * len(cols), 1.75 * len(rows)))
    axes = np.atleast_2d(axes)
    for r, (model, i) in enumerate(rows):
        cfg = model.config
        pred = model.predict(a["rgb"][i:i + 1])[0]
        kp_true = a[f"kp_{cfg.scheme}"][i]
        k = min(keypoint, cfg.n_keypoints - 1)
        true_maps = encode(cfg.representation, kp_true, cfg.input_size, a["mask"][i])
        panels = [a["rgb"][i], a["mask"][i], pred.mask,
                  to_display(cfg.representation, true_maps, None if cfg.representation ==
                             "heatmap" else k),
                  to_display(cfg.representation, pred.maps, None if cfg.representation ==
                             "heatmap" else k),
                  a["rgb"][i]]
        for c, img in enumerate(panels):
            ax = axes[r, c]
            ax.imshow(img, cmap="gray" if np.ndim(img) == 2 else None,
                      vmin=0, vmax=1 if np.ndim(img) == 2 else None)
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(cols[c], fontsize=8)
        ax = axes[r, -1]
        ax.scatter(kp_true[:, 0], kp_true[:, 1], s=22, facecolors="none", edgecolors="lime",
                   linewidths=1.0)
        ax.scatter(pred.keypoints_uv[:, 0], pred.keypoints_uv[:, 1], s=16, marker="x",
                   c="red", linewidths=1.0)
        for j, (u, v) in enumerate(pred.keypoints_uv):
            ax.text(u + 2, v - 2, str(j + 1), color="cyan", fontsize=5)
        ax.set_xlim(0, cfg.input_size - 1)
        ax.set_ylim(cfg.input_size - 1, 0)
        axes[r, 0].set_ylabel(f"{cfg.representation}\n{cfg.scheme}", fontsize=7)
    fig.tight_layout(pad=0.3)
    fig.savefig(path, dpi=110)
    plt.close(fig)
