"""One training loop for both models: the run's files, resume, the learning-rate schedule,
an epoch of optimizer steps behind a progress bar, the atomic checkpoints and the curves.

Each model's ``train`` module keeps what is its own and hands it to :func:`fit`, as
torchvision's detection references keep ``train_one_epoch`` and ``evaluate`` apart from
``main``: how a batch becomes a loss, the validation pass and the epoch's record, which
epoch is the best, when to stop, what the checkpoint records and how the curves look.

After every epoch a run writes, each atomically (:func:`perception.checkpoint.atomic_save`):

- ``CKPT``: the weights of the best epoch so far (``best_epoch``; a model without a notion
  of best names the latest) with the history and the model's metadata;
- ``CKPT.resume.pt``: the latest weights, the optimizer and the history, for ``--resume``;
- ``CKPT``'s ``.png``: the model's curves.

Shuffling and augmentation draw from one generator seeded by ``(seed, first epoch)``, so a
run resumed at an epoch repeats the draws a run started there would make.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from perception.checkpoint import atomic_save

BatchLoss = Callable[[np.ndarray, np.random.Generator], tuple]
"""``(record indices, rng) -> (loss tensor, {part: float})``: one batch's forward pass."""


@dataclass(frozen=True)
class EpochStats:
    """What one epoch of training measured.

    Attributes:
        means: ``"loss"`` and the model's loss parts, averaged over the records seen.
        n: records seen.
        train_s: wall time of the epoch's optimizer steps (s).
    """

    means: dict[str, float]
    n: int
    train_s: float


def start_run(out: str | Path, threads: int) -> tuple[Path, Path]:
    """Torch threads, the checkpoint's folder; returns (CKPT, CKPT.resume.pt)."""
    import torch

    if threads:
        torch.set_num_threads(threads)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    return out, out.with_name(out.stem + ".resume.pt")


def read_resume(resume_path: Path, resume: bool) -> dict | None:
    """An earlier run's resume state, when ``resume`` is asked for and the file exists."""
    if not (resume and resume_path.exists()):
        return None
    import torch

    return torch.load(resume_path, map_location="cpu", weights_only=True)


def restore(state: dict, net, opt) -> tuple[list[dict], int]:
    """Loads a resume state's weights and optimizer; returns (history, epochs done)."""
    net.load_state_dict(state["state_dict"])
    opt.load_state_dict(state["optimizer"])
    return list(state["history"]), int(state["epoch"])


def lr_schedule(peak: float, total_steps: int, *, cosine: bool, floor: float = 0.01,
                warmup_steps: int = 0) -> Callable[[int], float]:
    """The learning rate at each optimizer step: a linear warm-up over ``warmup_steps``,
    then ``peak`` (constant) or a cosine from ``peak`` down to ``floor * peak`` at
    ``total_steps``."""

    def lr_at(step: int) -> float:
        if step < warmup_steps:
            return peak * (step + 1) / warmup_steps
        if cosine:
            return peak * (floor + (1 - floor) * 0.5 *
                           (1 + math.cos(math.pi * step / total_steps)))
        return peak

    return lr_at


def n_parameters(net) -> int:
    """The network's parameter count (what checkpoints record as ``n_parameters``)."""
    return sum(p.numel() for p in net.parameters())


def budget_spent(history: list[dict], minutes: float) -> bool:
    """Whether the epochs so far trained for ``minutes`` (0: no budget)."""
    return bool(minutes) and sum(h.get("train_s", 0.0) for h in history) >= 60.0 * minutes


def train_one_epoch(net, opt, train_idx: np.ndarray, rng: np.random.Generator, *,
                    batch_size: int, lr_at: Callable[[int], float], first_step: int,
                    batch_loss: BatchLoss, desc: str, progress: bool = True,
                    clip_grad_norm: float | None = None, parts: tuple[str, ...] = (),
                    loss_digits: int = 4) -> EpochStats:
    """One pass over ``train_idx`` in an order drawn from ``rng``, batch by batch: the
    scheduled learning rate, ``batch_loss``, backward, optional gradient-norm clipping and
    an optimizer step. ``parts`` names the loss parts ``batch_loss`` reports."""
    import torch
    from tqdm import tqdm

    net.train()
    t0 = time.perf_counter()
    order = rng.permutation(train_idx)
    steps = math.ceil(len(train_idx) / batch_size)
    sums = {"loss": 0.0, **dict.fromkeys(parts, 0.0)}
    n = 0
    bar = tqdm(range(steps), desc=desc, unit="batch", disable=not progress, leave=False)
    for s in bar:
        b = order[s * batch_size:(s + 1) * batch_size]
        for group in opt.param_groups:
            group["lr"] = lr_at(first_step + s)
        loss, loss_parts = batch_loss(b, rng)
        opt.zero_grad()
        loss.backward()
        if clip_grad_norm:
            torch.nn.utils.clip_grad_norm_(net.parameters(), clip_grad_norm)
        opt.step()
        sums["loss"] += loss.detach().item() * len(b)
        for k, v in loss_parts.items():
            sums[k] += v * len(b)
        n += len(b)
        bar.set_postfix(loss=f"{sums['loss'] / n:.{loss_digits}f}")
    train_s = time.perf_counter() - t0
    return EpochStats({k: v / max(n, 1) for k, v in sums.items()}, n, train_s)


def save_epoch(out: Path, resume_path: Path, net, opt, *, metadata: dict, history: list[dict],
               epoch: int, best_epoch: int | None, resume_extra: dict | None = None) -> None:
    """The checkpoints after ``epoch`` (1-based): ``out`` with the latest weights when
    ``epoch`` is ``best_epoch`` (or ``out`` does not exist yet), else with the weights it
    holds, the best so far; and the resume state. ``metadata`` (format, version, config,
    history, command, data, seeds, ...) is written to ``out`` either way."""
    import torch

    if best_epoch != epoch and out.exists():
        kept = torch.load(out, map_location="cpu", weights_only=True)  # the best so far
        atomic_save({**metadata, "state_dict": kept["state_dict"], "best_epoch": best_epoch}, out)
    else:
        atomic_save({**metadata, "state_dict": net.state_dict(), "best_epoch": epoch}, out)
    atomic_save({"config": metadata["config"], "state_dict": net.state_dict(),
                 "optimizer": opt.state_dict(), "history": history, "epoch": epoch,
                 **(resume_extra or {})}, resume_path)


def fit(net, opt, train_idx: np.ndarray, *, out: Path, resume_path: Path, epochs: int,
        batch_size: int, seed: int, lr_at: Callable[[int], float], batch_loss: BatchLoss,
        validate: Callable[[int, EpochStats], dict],
        best_epoch: Callable[[list[dict]], int | None],
        stop: Callable[[list[dict]], str | None],
        metadata: Callable[[list[dict]], dict],
        plot: Callable[[list[dict], Path], None],
        report: Callable[[dict, bool], str] | None = None,
        resume_extra: Callable[[list[dict]], dict] | None = None,
        history: list[dict] | None = None, start_epoch: int = 0,
        clip_grad_norm: float | None = None, parts: tuple[str, ...] = (),
        loss_digits: int = 4, progress: bool = True) -> list[dict]:
    """Trains ``net`` from ``start_epoch`` to ``epochs``; returns the whole history.

    Per epoch: ``stop(history)`` (None: go on; a message, printed unless empty: stop),
    :func:`train_one_epoch`, ``validate(epoch, stats)`` (the epoch's record, with an
    ``epoch`` key, 1-based), ``report(record, is_best)`` (the line printed),
    :func:`save_epoch` with ``metadata(history)``, ``best_epoch(history)`` and
    ``resume_extra(history)``, then ``plot(history, CKPT.png)``.
    """
    from tqdm import tqdm

    history = list(history or [])
    steps = math.ceil(len(train_idx) / batch_size)
    rng = np.random.default_rng([seed, start_epoch])
    for epoch in range(start_epoch, epochs):
        reason = stop(history)
        if reason is not None:
            if progress and reason:
                tqdm.write(reason)
            break
        stats = train_one_epoch(net, opt, train_idx, rng, batch_size=batch_size, lr_at=lr_at,
                                first_step=epoch * steps, batch_loss=batch_loss,
                                desc=f"epoch {epoch + 1}/{epochs}", progress=progress,
                                clip_grad_norm=clip_grad_norm, parts=parts,
                                loss_digits=loss_digits)
        history.append(validate(epoch, stats))
        best = best_epoch(history)
        if progress and report is not None:
            tqdm.write(report(history[-1], best == epoch + 1))
        save_epoch(out, resume_path, net, opt, metadata=metadata(history), history=history,
                   epoch=epoch + 1, best_epoch=best,
                   resume_extra=resume_extra(history) if resume_extra else None)
        plot(history, out.with_suffix(".png"))
    return history
