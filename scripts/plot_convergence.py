"""Learning curves of keypoint checkpoints on one plot: validation keypoint error (median,
px) against training wall-clock time, from each checkpoint's history.

    python scripts/plot_convergence.py runs/convergence/*.pt \
        --out docs/keypoints/converged/curves.png

A run's best epoch (the weights its checkpoint keeps with early stopping) is marked.
Also prints a Markdown table: epochs run, best epoch, its error, the training minutes.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

KEY = "val_keypoint_error_px_median"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoints", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()

    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    print("| model | epochs run | best epoch | best val. error (px) | last val. error (px) "
          "| training min |")
    print("|---|---:|---:|---:|---:|---:|")
    for path in args.checkpoints:
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
        history = ckpt["history"]
        minutes = np.cumsum([h["train_s"] for h in history]) / 60
        error = np.array([h[KEY] for h in history])
        best = int(np.nanargmin(error))
        (line,) = ax.plot(minutes, error, marker=".", label=path.stem)
        ax.plot(minutes[best], error[best], "o", ms=9, mfc="none", color=line.get_color())
        print(f"| {path.stem} | {len(history)} | {history[best]['epoch']} | {error[best]:.2f} "
              f"| {error[-1]:.2f} | {minutes[-1]:.0f} |")
    ax.set_xlabel("training time on one core (min)")
    ax.set_ylabel("validation keypoint error, median (px)")
    ax.set_yscale("log")
    ax.yaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
    ax.yaxis.set_minor_formatter(matplotlib.ticker.ScalarFormatter())
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    ax.set_title("Keypoint representations trained to their budget (circle: best epoch)")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)


if __name__ == "__main__":
    main()
