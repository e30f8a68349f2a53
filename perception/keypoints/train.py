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
(small: weights and history only; with ``patience``, the best epoch's);
``CKPT.resume.pt`` holds the optimizer for ``--resume``. With ``init`` (``--init W``) the
run starts from the weights of checkpoint ``W`` (fine-tuning, with a fresh optimizer and
schedule), and records ``W``, its command and its training seeds. The loop, resume, schedule
and checkpoints are :mod:`perception.training`'s, shared with the detector.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from perception.checkpoint import WeightsError, checkpoint_train_seeds, load_checkpoint
from perception.defaults import KEYPOINT_EPOCHS
from perception.figures import pyplot, save_figure
from perception.keypoints.data import CropSet, load
from perception.keypoints.encodings import MAP_LOSSES, decode, encode_batch
from perception.keypoints.model import CHECKPOINT_FORMAT, CHECKPOINT_VERSION, TRAIN_COMMAND
from perception.keypoints.unet import KeypointUNet, UNetConfig
from perception.shards import as_ranges, split_by_scene, training_seeds
from perception.training import (
    EpochStats,
    budget_spent,
    fit,
    lr_schedule,
    n_parameters,
    read_resume,
    restore,
    start_run,
)
from sim.errors import ParameterError, ResumeError

MAP_LOSS_WEIGHT = {"heatmap": 1000.0, "color": 10.0, "masked_color": 10.0}
JITTER_SIZE = 153
VAL_DECODE_CROPS = 96


@dataclass(frozen=True)
class TrainOptions:
    representation: str = "color"
    scheme: str = "axis"
    width: float = 1.0
    epochs: int = KEYPOINT_EPOCHS
    batch_size: int = 32
    lr: float = 2e-4
    val_fraction: float = 0.1
    seed: int = 0
    threads: int = 0  # 0: torch's default
    max_train_crops: int = 0  # 0: all
    schedule: str = "constant"  # or "cosine": lr decays to 1 % over the run
    patience: int = 0  # stop after this many epochs without a better validation error (0: off)
    time_budget_min: float = 0.0  # stop after the epoch that passes this much training time
    photometric: str = "mild"  # or "mars": dust films, low-sun shadows and gamma as well
    init: str = ""  # a checkpoint to start from (its weights; a fresh optimizer and schedule)
    map_loss: str = "image"  # or "mask" (masked_color only): the maps' error on the tube only

    def __post_init__(self) -> None:
        if self.map_loss not in MAP_LOSSES:
            raise ParameterError(f"map_loss {self.map_loss!r}; allowed: "
                                 f"{', '.join(MAP_LOSSES)}", key="map_loss",
                                 value=self.map_loss, allowed=MAP_LOSSES)
        if self.map_loss == "mask" and self.representation != "masked_color":
            raise ParameterError(f"map_loss 'mask' is for masked_color (only its voters are "
                                 f"the mask's pixels), not {self.representation!r}; use "
                                 f"map_loss 'image'", key="map_loss", value=self.map_loss,
                                 allowed=("image",))


REGOLITH_RGB = (0.62, 0.45, 0.32)
"""A dust film's colour (the mean of the rendered regolith textures, roughly)."""


def mars_photometric(rgb, rng: np.random.Generator):
    """Photometric changes of the hard scenarios on a (B, 3, S, S) batch in [0, 1]: a
    dust film (the whole crop pulled toward the regolith's colour and desaturated), a
    soft-edged shadow across part of the crop (a low sun's, a rock's), and a gamma
    change; each on about half the crops."""
    import torch

    B, _, S, _ = rgb.shape
    out = rgb.clone()
    dust = torch.from_numpy(rng.uniform(0.0, 0.5, (B, 1, 1, 1)) *
                            (rng.random((B, 1, 1, 1)) < 0.5)).float()
    grey = out.mean(dim=1, keepdim=True)
    film = torch.tensor(REGOLITH_RGB).view(1, 3, 1, 1) * (0.6 + 0.8 * grey)
    out = out * (1 - dust) + film * dust
    yy, xx = torch.meshgrid(torch.arange(S, dtype=torch.float32),
                            torch.arange(S, dtype=torch.float32), indexing="ij")
    for b in np.flatnonzero(rng.random(B) < 0.5):
        theta = rng.uniform(0, 2 * np.pi)
        d = (xx - S / 2) * np.cos(theta) + (yy - S / 2) * np.sin(theta) - rng.uniform(-0.4, 0.4) * S
        edge = torch.sigmoid(d / max(rng.uniform(1.0, 8.0), 1e-3))
        out[b] = out[b] * (1 - float(rng.uniform(0.35, 0.75)) * edge)
    gamma = torch.from_numpy(np.where(rng.random((B, 1, 1, 1)) < 0.5,
                                      rng.uniform(0.7, 1.5, (B, 1, 1, 1)), 1.0)).float()
    return out.clamp(1e-4, 1.0) ** gamma


def augment(rgb, mask, kp, rng: np.random.Generator, *, jitter: bool = True,
            photometric: bool | str = True):
    """The paper's random jitter on a batch (tensors), keypoints moved to match.

    ``photometric``: False, True (mild gain, tint, contrast and noise) or ``"mars"``
    (:func:`mars_photometric` first, then the mild ones)."""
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
    if photometric == "mars":
        rgb = mars_photometric(rgb, rng)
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


MAP_LOSS_DILATE_PX = 2
"""The ``mask`` map loss counts the true mask grown by this much: the decoder's voters are
the *predicted* mask's pixels, which reach a pixel or two past the true outline."""


def loss_fn(out, mask, kp, representation: str, map_loss: str = "image"):
    """The mask's binary cross-entropy plus the weighted mean squared error of the maps:
    over the whole crop (``map_loss="image"``, the paper's), or over the tube's pixels
    only (``"mask"``, PVNet's, for ``masked_color``, whose voters are those pixels)."""
    import torch.nn.functional as F  # noqa: N812

    S = out.shape[-1]
    target = encode_batch(representation, kp, S, mask)
    l_mask = F.binary_cross_entropy_with_logits(out[:, 0], mask.float())
    if map_loss == "mask":
        k = 2 * MAP_LOSS_DILATE_PX + 1
        region = F.max_pool2d(mask.float()[:, None], k, stride=1, padding=MAP_LOSS_DILATE_PX)
        sq = (out[:, 1:] - target) ** 2 * region
        l_maps = sq.sum() / (region.sum() * target.shape[1]).clamp(min=1.0)
    else:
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


def load_many(data_dirs: str | Path | list[str | Path]) -> CropSet:
    """The crops of one or several dataset folders, concatenated."""
    dirs = [data_dirs] if isinstance(data_dirs, str | Path) else list(data_dirs)
    sets = [load(d) for d in dirs]
    if len(sets) == 1:
        return sets[0]
    return CropSet({k: np.concatenate([cs.arrays[k] for cs in sets]) for k in sets[0].arrays})


def train(data_dir: str | Path | list[str | Path], out: str | Path, options: TrainOptions, *,
          val_data: str | Path | None = None, resume: bool = False, progress: bool = True,
          command: str = "") -> list[dict]:
    """Trains (or resumes) one U-Net; returns the per-epoch history.

    Args:
        data_dir: one or several dataset folders (``fetchbench dataset keypoints``).
        val_data: a dataset folder of development seeds to validate on (every crop's
            keypoint error each epoch); without it, ``options.val_fraction`` of the
            training scenes are held out. With ``options.patience`` the run stops after
            that many epochs without a lower median validation keypoint error, and
            ``out`` keeps the best epoch's weights (``best_epoch``).
    """
    import torch

    out, resume_path = start_run(out, options.threads)
    dirs = [data_dir] if isinstance(data_dir, str | Path) else list(data_dir)
    crops = load_many(dirs)
    if val_data is not None:
        val_set = load(val_data)
        n_train = len(crops)
        crops = CropSet({k: np.concatenate([crops.arrays[k], val_set.arrays[k]])
                         for k in crops.arrays})
        train_idx, val_idx = np.arange(n_train), np.arange(n_train, len(crops))
    else:
        train_idx, val_idx = split_by_scene(crops, options.val_fraction, seed=options.seed)
    if options.max_train_crops:
        train_idx = train_idx[:options.max_train_crops]
    config = UNetConfig.for_scheme(options.representation, options.scheme, options.width)
    torch.manual_seed(options.seed)
    net = KeypointUNet(config)
    init = _init_weights(net, options.init) if options.init else None
    opt = torch.optim.Adam(net.parameters(), lr=options.lr, betas=(0.5, 0.999))
    history: list[dict] = []
    start_epoch = 0
    state = read_resume(resume_path, resume)
    if state is not None:
        if state.get("config") != config.to_json():
            raise ResumeError(f"{resume_path} was trained with {state.get('config')}, "
                              f"not {config.to_json()}", path=resume_path,
                              reason="other_options")
        # A state from before the option was recorded was trained with the crop's error.
        trained_with = state.get("map_loss", "image")
        if trained_with != options.map_loss:
            raise ResumeError(f"{resume_path} was trained with map_loss {trained_with!r}, "
                              f"not {options.map_loss!r}", path=resume_path,
                              reason="other_options")
        history, start_epoch = restore(state, net, opt)
    steps = math.ceil(len(train_idx) / options.batch_size)
    lr_at = lr_schedule(options.lr, steps * options.epochs, cosine=options.schedule == "cosine",
                        floor=0.01)
    n_decode = len(val_idx) if val_data is not None else min(VAL_DECODE_CROPS, len(val_idx))
    val_decode = val_idx[np.linspace(0, len(val_idx) - 1, n_decode).astype(int)] \
        if len(val_idx) else val_idx
    photometric = "mars" if options.photometric == "mars" else True

    def batch_loss(b: np.ndarray, rng: np.random.Generator):
        rgb, mask, kp = _batch(crops, b, options.scheme)
        rgb, mask, kp = augment(rgb, mask, kp, rng, photometric=photometric)
        loss, _, _ = loss_fn(net(rgb), mask, kp, options.representation, options.map_loss)
        return loss, {}

    def validate(epoch: int, stats: EpochStats) -> dict:
        val_loss = _val_loss(net, crops, val_idx, options)
        errs = keypoint_errors_px(net, crops, val_decode, options.scheme)
        return {"epoch": epoch + 1, "train_loss": stats.means["loss"], "val_loss": val_loss,
                "val_keypoint_error_px_median": float(np.median(errs)) if len(errs) else None,
                "train_s": round(stats.train_s, 1),
                "crops_per_s": round(stats.n / stats.train_s, 1)}

    def report(rec: dict, best: bool) -> str:
        return (f"epoch {rec['epoch']}: train {rec['train_loss']:.4f}  val {rec['val_loss']:.4f}"
                f"  val keypoint error {rec['val_keypoint_error_px_median']:.2f} px  "
                f"({rec['crops_per_s']:.0f} crops/s)")

    def metadata(history: list[dict]) -> dict:
        return {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION,
                "config": config.to_json(), "history": history, "command": command,
                "data": [str(d) for d in dirs] if len(dirs) > 1 else str(dirs[0]),
                "val_data": str(val_data) if val_data is not None else None,
                "train_seeds": as_ranges(
                    s for a, b in training_seeds(dirs) + (init["train_seeds"] if init else [])
                    for s in range(a, b)),
                "init": init,
                "val_seeds": training_seeds(val_data) if val_data is not None else [],
                "n_train": int(len(train_idx)), "n_val": int(len(val_idx)),
                "n_parameters": n_parameters(net), "options": asdict(options)}

    def best_epoch(history: list[dict]) -> int | None:
        # Without early stopping CKPT holds the latest epoch.
        return _best_epoch(history) if options.patience else history[-1]["epoch"]

    def plot(history: list[dict], path: Path) -> None:
        plot_history(history, path, title=f"{config.representation} / {config.scheme}")

    return fit(net, opt, train_idx, out=out, resume_path=resume_path, epochs=options.epochs,
               batch_size=options.batch_size, seed=options.seed, lr_at=lr_at,
               batch_loss=batch_loss, validate=validate, best_epoch=best_epoch,
               stop=lambda history: "" if _should_stop(history, options) else None,
               metadata=metadata, plot=plot, report=report, history=history,
               start_epoch=start_epoch, loss_digits=4, progress=progress,
               resume_extra=lambda history: {"map_loss": options.map_loss})


def _init_weights(net: KeypointUNet, path: str) -> dict:
    """Loads the weights of checkpoint ``path`` into ``net`` (fine-tuning starts from
    them) and returns what the new checkpoint records of it: the file, the command that
    trained it, its epochs and its training seeds (which the new weights have seen too).

    Raises:
        WeightsError: ``path`` is no keypoint checkpoint, or one of another network.
    """
    ckpt = load_checkpoint(path, CHECKPOINT_FORMAT, "keypoint", TRAIN_COMMAND)
    if ckpt.get("config") != net.config.to_json():
        raise WeightsError(f"--init {path} holds a {ckpt.get('config')} network, not the "
                           f"{net.config.to_json()} this training makes; give the same "
                           "--repr, --scheme and --width")
    net.load_state_dict(ckpt["state_dict"])
    return {"path": str(path), "command": ckpt.get("command", ""),
            "epochs": len(ckpt.get("history") or []),
            "train_seeds": checkpoint_train_seeds(ckpt)}


def _best_epoch(history: list[dict]) -> int | None:
    """The epoch with the lowest median validation keypoint error (None without one)."""
    scored = [h for h in history if h.get("val_keypoint_error_px_median") is not None]
    return min(scored, key=lambda h: h["val_keypoint_error_px_median"])["epoch"] \
        if scored else None


def _should_stop(history: list[dict], options: TrainOptions) -> bool:
    """Early stopping (``patience`` epochs without a better validation error) or the
    training-time budget spent."""
    if budget_spent(history, options.time_budget_min):
        return True
    best = _best_epoch(history)
    return bool(options.patience and best is not None and
                history[-1]["epoch"] - best >= options.patience)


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
            loss, _, _ = loss_fn(net(rgb), mask, kp, options.representation, options.map_loss)
            tot += loss.detach().item() * len(b)
    return tot / len(val_idx)


def plot_history(history: list[dict], path: Path, title: str = "") -> None:
    """Loss curves (train, validation) and the validation keypoint error (the paper's Fig. 8)."""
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
