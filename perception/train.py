"""Training the keypoint U-Net on rendered crops (CPU), with validation, checkpoints and resume.

The recipe is the paper's (§4.3): weights from N(0, 0.02); Adam, lr 2e-4,
betas (0.5, 0.999); MSE on the maps; the random jitter (resize 128 -> 153, random
crop back to 128), here with mild photometric jitter as well. The mask head
adds a binary cross-entropy. MSE weights per representation put the maps and
the mask on a similar scale at the start: a 2-px Gaussian covers ~0.1 % of a
crop, so heatmaps need a large weight or the net learns to output zeros.

Every epoch ends with a validation pass (whole scenes held out, no leakage
between views of one scene): loss, and the median keypoint error of decoded
predictions on a fixed subset. ``CKPT`` gets the latest weights each epoch
(small: weights and history only); ``CKPT.resume.pt`` holds the optimizer for
``--resume``.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from perception.dataset import CropSet, load, split_by_scene, training_seeds
from perception.encodings import decode, encode_batch
from perception.keypoints import CHECKPOINT_FORMAT, CHECKPOINT_VERSION
from perception.unet import KeypointUNet, UNetConfig, n_parameters

MAP_LOSS_WEIGHT = {"heatmap": 1000.0, "color": 10.0, "masked_color": 10.0}
JITTER_SIZE = 153
VAL_DECODE_CROPS = 96


@dataclass(frozen=True)
class TrainOptions:
    representation: str = "color"
    scheme: str = "axis"
    width: float = 1.0
    epochs: int = 10
    batch_size: int = 32
    lr: float = 2e-4
    val_fraction: float = 0.1
    seed: int = 0
    threads: int = 0  # 0: torch's default
    max_train_crops: int = 0  # 0: all
    schedule: str = "constant"  # or "cosine": lr decays to 1 % over the run


def start_run(out: str | Path, threads: int) -> tuple[Path, Path]:
    """Torch threads, the checkpoint's folder; returns (CKPT, CKPT.resume.pt)."""
    import torch

    if threads:
        torch.set_num_threads(threads)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    return out, out.with_name(out.stem + ".resume.pt")


def _atomic_save(obj, path: Path) -> None:
    import torch

    tmp = path.with_name(f".{path.name}.tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def augment(rgb, mask, kp, rng: np.random.Generator, *, jitter: bool = True,
            photometric: bool = True):
    """The paper's random jitter on a batch (tensors), keypoints moved to match."""
    import torch
    import torch.nn.functional as F  # noqa: N812

    B, _, S, _ = rgb.shape
    if jitter:
        big = F.interpolate(rgb, size=(JITTER_SIZE, JITTER_SIZE), mode="bilinear",
                            align_corners=False)
        bigm = F.interpolate(mask[:, None].float(), size=(JITTER_SIZE, JITTER_SIZE),
                             mode="nearest")[:, 0]
        off = rng.integers(0, JITTER_SIZE - S + 1, size=(B, 2))
        rgb = torch.stack([big[b, :, off[b, 1]:off[b, 1] + S, off[b, 0]:off[b, 0] + S]
                           for b in range(B)])
        mask = torch.stack([bigm[b, off[b, 1]:off[b, 1] + S, off[b, 0]:off[b, 0] + S]
                            for b in range(B)]) > 0.5
        f = JITTER_SIZE / S
        kp = (kp + 0.5) * f - 0.5 - torch.from_numpy(off).float()[:, None, :]
    if photometric:
        gain = torch.from_numpy(rng.uniform(0.7, 1.3, (B, 1, 1, 1))).float()
        tint = torch.from_numpy(rng.uniform(0.93, 1.07, (B, 3, 1, 1))).float()
        mean = rgb.mean(dim=(1, 2, 3), keepdim=True)
        contrast = torch.from_numpy(rng.uniform(0.75, 1.25, (B, 1, 1, 1))).float()
        rgb = ((rgb - mean) * contrast + mean) * gain * tint
        rgb = rgb + torch.randn_like(rgb) * float(rng.uniform(0.0, 0.02))
        rgb = rgb.clamp(0.0, 1.0)
    return rgb, mask, kp


def _batch(crops: CropSet, idx: np.ndarray, scheme: str):
    import torch

    rgb = torch.from_numpy(crops.arrays["rgb"][idx]).permute(0, 3, 1, 2).float() / 255
    mask = torch.from_numpy(crops.arrays["mask"][idx].astype(bool))
    kp = torch.from_numpy(crops.arrays[f"kp_{scheme}"][idx]).float()
    return rgb, mask, kp


def loss_fn(out, mask, kp, representation: str):
    import torch.nn.functional as F  # noqa: N812

    S = out.shape[-1]
    target = encode_batch(representation, kp, S, mask)
    l_mask = F.binary_cross_entropy_with_logits(out[:, 0], mask.float())
    l_maps = F.mse_loss(out[:, 1:], target)
    return (l_mask + MAP_LOSS_WEIGHT[representation] * l_maps, l_mask.detach().item(),
            l_maps.detach().item())


def keypoint_errors_px(net: KeypointUNet, crops: CropSet, idx: np.ndarray,
                       scheme: str) -> np.ndarray:
    """Per keypoint errors (px) of decoded predictions on ``idx`` (eval mode, no aug)."""
    import torch

    net.eval()
    cfg = net.config
    errs = []
    with torch.inference_mode():
        for i in range(0, len(idx), 32):
            b = idx[i:i + 32]
            rgb, _, kp = _batch(crops, b, scheme)
            y = net(rgb)
            masks = (torch.sigmoid(y[:, 0]) > 0.5).numpy()
            maps = y[:, 1:].numpy()
            for j in range(len(b)):
                uv, _ = decode(cfg.representation, maps[j], cfg.n_keypoints, masks[j])
                errs.append(np.linalg.norm(uv - kp[j].numpy(), axis=1))
    return np.concatenate(errs) if errs else np.zeros(0)


def train(data_dir: str | Path, out: str | Path, options: TrainOptions, *,
          resume: bool = False, progress: bool = True, command: str = "") -> list[dict]:
    """Trains (or resumes) one U-Net; returns the per-epoch history."""
    import torch
    from tqdm import tqdm

    out, resume_path = start_run(out, options.threads)
    crops = load(data_dir)
    train_idx, val_idx = split_by_scene(crops, options.val_fraction, seed=options.seed)
    if options.max_train_crops:
        train_idx = train_idx[:options.max_train_crops]
    config = UNetConfig.for_scheme(options.representation, options.scheme, options.width)
    torch.manual_seed(options.seed)
    net = KeypointUNet(config)
    opt = torch.optim.Adam(net.parameters(), lr=options.lr, betas=(0.5, 0.999))
    history: list[dict] = []
    start_epoch = 0
    if resume and resume_path.exists():
        state = torch.load(resume_path, map_location="cpu", weights_only=True)
        if state.get("config") != config.to_json():
            raise ValueError(f"{resume_path} was trained with {state.get('config')}, "
                             f"not {config.to_json()}; drop --resume or change --out")
        net.load_state_dict(state["state_dict"])
        opt.load_state_dict(state["optimizer"])
        history = list(state["history"])
        start_epoch = int(state["epoch"])
    steps = math.ceil(len(train_idx) / options.batch_size)
    total_steps = steps * options.epochs

    def lr_at(step: int) -> float:
        if options.schedule == "cosine":
            return options.lr * (0.01 + 0.99 * 0.5 * (1 + math.cos(math.pi * step / total_steps)))
        return options.lr

    rng = np.random.default_rng([options.seed, start_epoch])
    val_decode = val_idx[np.linspace(0, len(val_idx) - 1, min(VAL_DECODE_CROPS, len(val_idx)))
                         .astype(int)] if len(val_idx) else val_idx
    for epoch in range(start_epoch, options.epochs):
        net.train()
        t0 = time.perf_counter()
        order = rng.permutation(train_idx)
        tot = n = 0.0
        bar = tqdm(range(steps), desc=f"epoch {epoch + 1}/{options.epochs}", unit="batch",
                   disable=not progress, leave=False)
        for s in bar:
            b = order[s * options.batch_size:(s + 1) * options.batch_size]
            rgb, mask, kp = _batch(crops, b, options.scheme)
            rgb, mask, kp = augment(rgb, mask, kp, rng)
            for group in opt.param_groups:
                group["lr"] = lr_at(epoch * steps + s)
            loss, _, _ = loss_fn(net(rgb), mask, kp, options.representation)
            opt.zero_grad()
            loss.backward()
            opt.step()
            tot += loss.detach().item() * len(b)
            n += len(b)
            bar.set_postfix(loss=f"{tot / n:.4f}")
        train_s = time.perf_counter() - t0
        val_loss = _val_loss(net, crops, val_idx, options)
        errs = keypoint_errors_px(net, crops, val_decode, options.scheme)
        rec = {"epoch": epoch + 1, "train_loss": tot / max(n, 1), "val_loss": val_loss,
               "val_keypoint_error_px_median": float(np.median(errs)) if len(errs) else None,
               "train_s": round(train_s, 1), "crops_per_s": round(n / train_s, 1)}
        history.append(rec)
        if progress:
            tqdm.write(f"epoch {epoch + 1}: train {rec['train_loss']:.4f}  val {val_loss:.4f}  "
                       f"val keypoint error {rec['val_keypoint_error_px_median']:.2f} px  "
                       f"({rec['crops_per_s']:.0f} crops/s)")
        ckpt = {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION,
                "config": config.to_json(), "state_dict": net.state_dict(),
                "history": history, "command": command, "data": str(data_dir),
                "train_seeds": training_seeds(data_dir),
                "n_train": int(len(train_idx)), "n_val": int(len(val_idx)),
                "n_parameters": n_parameters(net)}
        _atomic_save(ckpt, out)
        _atomic_save({"config": config.to_json(), "state_dict": net.state_dict(),
                      "optimizer": opt.state_dict(), "history": history, "epoch": epoch + 1},
                     resume_path)
        plot_history(history, out.with_suffix(".png"), title=f"{config.representation} / "
                     f"{config.scheme}")
    return history


def _val_loss(net: KeypointUNet, crops: CropSet, val_idx: np.ndarray,
              options: TrainOptions) -> float:
    import torch

    if len(val_idx) == 0:
        return float("nan")
    net.eval()
    tot = 0.0
    with torch.inference_mode():
        for i in range(0, len(val_idx), 64):
            b = val_idx[i:i + 64]
            rgb, mask, kp = _batch(crops, b, options.scheme)
            loss, _, _ = loss_fn(net(rgb), mask, kp, options.representation)
            tot += loss.detach().item() * len(b)
    return tot / len(val_idx)


def plot_history(history: list[dict], path: Path, title: str = "") -> None:
    """Loss curves (train, validation) and the validation keypoint error (the paper's Fig. 8)."""
    from perception.figures import pyplot, save_figure

    plt = pyplot()

    ep = [h["epoch"] for h in history]
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.4))
    ax[0].plot(ep, [h["train_loss"] for h in history], "o-", label="train")
    ax[0].plot(ep, [h["val_loss"] for h in history], "s-", label="validation")
    ax[0].set_xlabel("epoch")
    ax[0].set_ylabel("loss (mask BCE + weighted map MSE)")
    ax[0].set_yscale("log")
    ax[0].legend()
    ax[1].plot(ep, [h["val_keypoint_error_px_median"] for h in history], "o-", color="C2")
    ax[1].set_xlabel("epoch")
    ax[1].set_ylabel("validation median keypoint error (px)")
    ax[1].set_ylim(bottom=0)
    fig.suptitle(title)
    save_figure(fig, path)


__all__ = ["TrainOptions", "train", "augment", "plot_history"]
