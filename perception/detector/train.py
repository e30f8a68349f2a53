"""Training the stage-1 detector from scratch on rendered frames (CPU).

Recipe: Adam (the paper's lr 3e-3 is for fine-tuning COCO weights; from scratch
here 1e-3 with a warm-up and a cosine decay), YOLOv3's loss with binary
cross-entropy on objectness and class and a GIoU loss on the boxes; anchors by
k-means over the training boxes; photometric (gain, contrast, tint, noise, blur)
and geometric (flip, scale, translation) augmentation on the letterboxed frame.

Positives: for each box, its centre's cell and every anchor whose shape
IoU with the box is at least ``ASSIGN_IOU`` (the best anchor always). Negatives:
all other anchors, except those whose prediction already overlaps a box by
``IGNORE_IOU`` (YOLOv3) and those mostly inside an *ignored* box (too little
visible to teach or penalise).

Every epoch ends with COCO AP on held-out scenes; the checkpoint keeps the best
epoch's weights (``CKPT``), ``CKPT.resume.pt`` the latest state for ``--resume``,
and training stops early when validation AP@0.5 has not improved for
``patience`` epochs. The loop, resume, schedule and checkpoints are
:mod:`perception.training`'s, shared with the keypoint U-Net.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from perception.defaults import DETECTOR_WIDTH
from perception.detector.data import FrameSet, load
from perception.detector.evaluate import coco_ap
from perception.detector.model import (
    CHECKPOINT_FORMAT,
    CHECKPOINT_VERSION,
    DEFAULT_ANCHORS,
    N_ANCHORS,
    STRIDE,
    DetectorConfig,
    TinyYolo,
    TubeDetector,
    decode_outputs,
    kmeans_anchors,
    letterbox,
)
from perception.figures import pyplot, save_figure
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

ASSIGN_IOU = 0.3
IGNORE_IOU = 0.5
BOX_GAIN = 5.0
MIN_AUG_BOX_PX = 2.0


@dataclass(frozen=True)
class DetectorTrainOptions:
    width: float = DETECTOR_WIDTH
    input_size: int = 416
    epochs: int = 30
    batch_size: int = 16
    lr: float = 1e-3
    val_fraction: float = 0.1
    patience: int = 8
    seed: int = 0
    threads: int = 0  # 0: torch's default
    max_train_frames: int = 0  # 0: all
    augment: bool = True
    frame_scale: float = 0.0  # see DetectorConfig; 0: letterbox every frame to input_size
    mars: bool = False  # augmentation also films tubes with dust and casts shadows
    time_budget_min: float = 0.0  # stop after the epoch that passes this much training time
    init: str = ""  # a detector checkpoint to start from (fine-tuning): its weights, anchors
    # and width; empty: from scratch with k-means anchors


# -- data -------------------------------------------------------------------------------
def frame_targets(frames: FrameSet, i: int, size: int) -> tuple[np.ndarray, np.ndarray,
                                                                 np.ndarray]:
    """Frame ``i`` letterboxed to ``size`` (frames larger than ``size`` as they are):
    image, boxes in input px, ignore flags."""
    img = frames.arrays["image"][i]
    boxes, ignore = frames.boxes(i)
    if max(img.shape[:2]) > size:
        return img, boxes.copy(), ignore.copy()
    img, scale, (px, py) = letterbox(img, size)
    return img, boxes * scale + [px, py, px, py], ignore.copy()


def _clip_boxes(boxes: np.ndarray, ignore: np.ndarray, S: int) -> tuple[np.ndarray, np.ndarray]:
    """Boxes clipped to an S x S image: under 40 % of their area left -> ignored; under 2 px
    or outside -> dropped."""
    if len(boxes) == 0:
        return boxes, ignore
    area = np.prod(boxes[:, 2:] - boxes[:, :2], axis=1)
    cb = boxes.clip(0, S)
    carea = np.prod(np.clip(cb[:, 2:] - cb[:, :2], 0, None), axis=1)
    keep = np.min(cb[:, 2:] - cb[:, :2], axis=1) >= MIN_AUG_BOX_PX
    ignore = ignore | (carea < 0.4 * np.maximum(area, 1e-9))
    return cb[keep], ignore[keep]


def window(img: np.ndarray, boxes: np.ndarray, ignore: np.ndarray, size: int,
           rng: np.random.Generator | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A ``size`` square cut from a frame larger than the network's training input.

    Three windows in four hold a random taught box (anywhere inside the window); the
    rest lie anywhere. Without ``rng``, the window is centred on the first box.
    """
    h, w = img.shape[:2]
    taught = np.flatnonzero(~ignore)
    if rng is None:
        c = ((boxes[0, :2] + boxes[0, 2:]) / 2) if len(boxes) else np.array([w / 2, h / 2])
    elif len(taught) and rng.random() < 0.75:
        b = boxes[rng.choice(taught)]
        c = (b[:2] + b[2:]) / 2 + rng.uniform(-0.35, 0.35, 2) * size
    else:
        c = rng.uniform([0, 0], [w, h])
    x0 = int(np.clip(round(c[0] - size / 2), 0, max(0, w - size)))
    y0 = int(np.clip(round(c[1] - size / 2), 0, max(0, h - size)))
    out = np.full((size, size, 3), 114, np.uint8)
    cut = img[y0:y0 + size, x0:x0 + size]
    out[:cut.shape[0], :cut.shape[1]] = cut
    boxes, ignore = _clip_boxes(boxes - [x0, y0, x0, y0], ignore, size)
    return out, boxes, ignore


REGOLITH_RGB = np.array([158.0, 115.0, 82.0])
"""A dust film's colour, roughly the rendered regolith's mean (uint8 scale)."""


def mars_augment(img: np.ndarray, boxes: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The hard scenarios' looks on a frame (float32 RGB, 0-255): each tube box filmed
    with dust toward the regolith's colour on about half the frames (what makes a dusty
    tube hard to tell from the ground), and a soft-edged shadow across the frame on
    about a third (a low sun's)."""
    x = img.astype(np.float32)
    if len(boxes) and rng.random() < 0.5:
        for b in boxes:
            x0, y0, x1, y1 = np.clip(np.round(b).astype(int), 0, [x.shape[1], x.shape[0]] * 2)
            if x1 > x0 and y1 > y0:
                patch = x[y0:y1, x0:x1]
                grey = patch.mean(axis=2, keepdims=True)
                film = REGOLITH_RGB * (0.6 + 0.8 * grey / 255.0)
                k = rng.uniform(0.2, 0.7)
                x[y0:y1, x0:x1] = patch * (1 - k) + film * k
    if rng.random() < 0.33:
        H, W = x.shape[:2]
        theta = rng.uniform(0, 2 * np.pi)
        yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
        d = (xx - W / 2) * np.cos(theta) + (yy - H / 2) * np.sin(theta) \
            - rng.uniform(-0.4, 0.4) * max(H, W)
        edge = 1.0 / (1.0 + np.exp(-d / rng.uniform(2.0, 15.0)))
        x *= (1 - rng.uniform(0.35, 0.75) * edge)[..., None]
    return x


def augment(img: np.ndarray, boxes: np.ndarray, ignore: np.ndarray,
            rng: np.random.Generator, *, mars: bool = False
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random flip, scale 0.7-1.4 and shift, then gain, contrast, tint, blur and noise;
    with ``mars``, :func:`mars_augment` first.

    A box cut to less than 40 % of its area by the new frame edge becomes ignored;
    one that leaves the frame or shrinks under 2 px is dropped.
    """
    S = img.shape[0]
    s = rng.uniform(0.7, 1.4)
    tx, ty = rng.uniform(-0.2, 0.2, 2) * S + (1 - s) * S / 2
    flip = rng.random() < 0.5
    M = np.array([[s * (-1 if flip else 1), 0, tx + (s * S if flip else 0)], [0, s, ty]])
    out = cv2.warpAffine(img, M, (S, S), flags=cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=(114, 114, 114))
    if len(boxes):
        xs = boxes[:, [0, 2]] * M[0, 0] + M[0, 2]
        ys = boxes[:, [1, 3]] * s + M[1, 2]
        boxes, ignore = _clip_boxes(np.column_stack([xs.min(1), ys.min(1), xs.max(1),
                                                     ys.max(1)]), ignore, S)
    x = mars_augment(out, boxes, rng) if mars else out.astype(np.float32)
    x = (x - x.mean()) * rng.uniform(0.7, 1.3) + x.mean()
    x = x * rng.uniform(0.65, 1.35) * rng.uniform(0.9, 1.1, 3)
    if rng.random() < 0.3:
        x = cv2.GaussianBlur(x, (0, 0), rng.uniform(0.3, 1.2))
    x = x + rng.normal(0, rng.uniform(0, 6), x.shape)
    return np.clip(x, 0, 255).astype(np.uint8), boxes, ignore


def make_batch(frames: FrameSet, idx: np.ndarray, size: int,
               rng: np.random.Generator | None, *, mars: bool = False):
    import torch

    imgs, targets = [], []
    for i in idx:
        img, boxes, ignore = frame_targets(frames, int(i), size)
        if img.shape[:2] != (size, size):
            img, boxes, ignore = window(img, boxes, ignore, size, rng)
        if rng is not None:
            img, boxes, ignore = augment(img, boxes, ignore, rng, mars=mars)
        imgs.append(img)
        targets.append((boxes.astype(np.float32), ignore.astype(bool)))
    x = torch.from_numpy(np.stack(imgs)).permute(0, 3, 1, 2).float() / 255
    return x, targets


# -- loss -------------------------------------------------------------------------------
def _wh_iou(wh: np.ndarray, anchors: np.ndarray) -> np.ndarray:
    inter = np.minimum(wh[:, None, 0], anchors[None, :, 0]) * \
        np.minimum(wh[:, None, 1], anchors[None, :, 1])
    return inter / (wh[:, None].prod(-1) + anchors[None].prod(-1) - inter)


def _giou(a, b):
    import torch

    lt = torch.max(a[:, :2], b[:, :2])
    rb = torch.min(a[:, 2:], b[:, 2:])
    inter = (rb - lt).clamp(min=0).prod(1)
    area_a = (a[:, 2:] - a[:, :2]).prod(1)
    area_b = (b[:, 2:] - b[:, :2]).prod(1)
    union = area_a + area_b - inter
    iou = inter / union.clamp(min=1e-9)
    clt = torch.min(a[:, :2], b[:, :2])
    crb = torch.max(a[:, 2:], b[:, 2:])
    c = (crb - clt).prod(1).clamp(min=1e-9)
    return iou - (c - union) / c


def _box_overlaps(pred, gt, *, over_pred: bool = False):
    """(N, 4) x (M, 4) torch xyxy -> (N, M) IoU, or intersection / pred area."""
    import torch

    lt = torch.max(pred[:, None, :2], gt[None, :, :2])
    rb = torch.min(pred[:, None, 2:], gt[None, :, 2:])
    inter = (rb - lt).clamp(min=0).prod(2)
    ap = (pred[:, 2:] - pred[:, :2]).prod(1)[:, None]
    if over_pred:
        return inter / ap.clamp(min=1e-9)
    ag = (gt[:, 2:] - gt[:, :2]).prod(1)[None, :]
    return inter / (ap + ag - inter).clamp(min=1e-9)


def yolo_loss(raw, anchors, targets: list[tuple[np.ndarray, np.ndarray]]):
    """YOLOv3's loss, summed per image and averaged over the batch.

    Returns (total, parts) with parts = {"box", "obj", "cls"} floats.
    """
    import torch
    import torch.nn.functional as F  # noqa: N812

    B, A, G, _, _ = raw.shape
    boxes, _ = decode_outputs(raw, anchors)
    anchors_np = anchors.detach().numpy()
    obj_logit, cls_logit = raw[..., 4], raw[..., 5]
    obj_t = torch.zeros_like(obj_logit)
    obj_w = torch.ones_like(obj_logit)  # 0 = no objectness loss
    box_loss = raw.new_zeros(())
    cls_loss = raw.new_zeros(())
    for b, (gt, ign) in enumerate(targets):
        if len(gt) == 0:
            continue
        pred = boxes[b].reshape(-1, 4).detach()
        gt_t = torch.from_numpy(gt)
        no_neg = torch.zeros(pred.shape[0], dtype=torch.bool)
        if (~ign).any():
            no_neg |= _box_overlaps(pred, gt_t[torch.from_numpy(~ign)]).max(1).values > IGNORE_IOU
        if ign.any():
            no_neg |= _box_overlaps(pred, gt_t[torch.from_numpy(ign)],
                                    over_pred=True).max(1).values > 0.5
        obj_w[b] = (~no_neg).float().view(A, G, G)
        pos = gt[~ign]
        if len(pos) == 0:
            continue
        wh = np.maximum(pos[:, 2:] - pos[:, :2], 1e-3)
        ious = _wh_iou(wh, anchors_np)
        cx = ((pos[:, 0] + pos[:, 2]) / 2 / STRIDE).astype(int).clip(0, G - 1)
        cy = ((pos[:, 1] + pos[:, 3]) / 2 / STRIDE).astype(int).clip(0, G - 1)
        sel_a, sel_i, sel_j, sel_g = [], [], [], []
        for g in range(len(pos)):
            anchors_g = set(np.flatnonzero(ious[g] >= ASSIGN_IOU).tolist())
            anchors_g.add(int(np.argmax(ious[g])))
            for a in sorted(anchors_g):
                sel_a.append(a)
                sel_i.append(cy[g])
                sel_j.append(cx[g])
                sel_g.append(g)
        ia, ii, ij = (torch.tensor(v) for v in (sel_a, sel_i, sel_j))
        obj_t[b, ia, ii, ij] = 1.0
        obj_w[b, ia, ii, ij] = 1.0
        pb = boxes[b, ia, ii, ij]
        tb = torch.from_numpy(pos[sel_g])
        box_loss = box_loss + (1.0 - _giou(pb, tb)).sum()
        cls_loss = cls_loss + F.binary_cross_entropy_with_logits(
            cls_logit[b, ia, ii, ij], torch.ones(len(sel_a)), reduction="sum")
    obj_loss = (F.binary_cross_entropy_with_logits(obj_logit, obj_t, reduction="none")
                * obj_w).sum()
    total = (BOX_GAIN * box_loss + obj_loss + cls_loss) / B
    return total, {"box": box_loss.item() / B, "obj": obj_loss.item() / B,
                   "cls": cls_loss.item() / B}


# -- training ---------------------------------------------------------------------------
def _fixed(options: dict) -> dict:
    """The options a resumed run must share (the epoch count may grow)."""
    return {k: v for k, v in options.items() if k not in ("epochs", "threads", "patience")}


def training_anchors(frames: FrameSet, idx: np.ndarray, size: int) -> np.ndarray:
    """k-means anchors (input pixels) over the non-ignored training boxes."""
    wh = []
    for i in idx:
        _, boxes, ignore = frame_targets(frames, int(i), size)
        wh.append(boxes[~ignore, 2:] - boxes[~ignore, :2])
    wh = np.concatenate(wh) if wh else np.zeros((0, 2))
    if len(wh) < 10 * N_ANCHORS:
        warnings.warn(f"only {len(wh)} training boxes: using the default anchors instead of "
                      "k-means", stacklevel=2)
        return np.array(DEFAULT_ANCHORS) * size / 416
    return kmeans_anchors(wh)


def train(data_dir: str | Path, out: str | Path, options: DetectorTrainOptions, *,
          val_data: str | Path | list[str | Path] | None = None, resume: bool = False,
          progress: bool = True, command: str = "") -> list[dict]:
    """Trains (or resumes) the detector; returns the per-epoch history.

    ``val_data``: dataset folder(s) of development seeds to validate on (AP each epoch,
    early stopping, the best epoch kept); without it ``options.val_fraction`` of the
    training scenes are held out.
    """
    import torch
    from tqdm import tqdm

    out, resume_path = start_run(out, options.threads)
    dirs = [data_dir] if isinstance(data_dir, str | Path) else list(data_dir)
    val_dirs = [] if val_data is None else \
        [val_data] if isinstance(val_data, str | Path) else list(val_data)
    frames = load(dirs + val_dirs)
    if options.frame_scale:
        # Frames stored at another scale than the network's would teach the wrong sizes.
        same = np.abs(frames.arrays["scale"] / options.frame_scale - 1) < 0.01
        if not same.any():
            raise ParameterError(f"no frame of {data_dir} is stored at scale "
                                 f"{options.frame_scale}", key="frame_scale",
                                 value=options.frame_scale,
                                 allowed=tuple(sorted(set(frames.arrays["scale"].tolist()))))
        if progress and not same.all():
            tqdm.write(f"using {int(same.sum())} of {len(frames)} frames: the others are "
                       f"stored at another scale than --frame-scale {options.frame_scale}")
        frames = frames.subset(np.flatnonzero(same))
    if val_dirs:
        val_seeds = training_seeds(val_dirs)
        seeds = frames.arrays["seed"]
        is_val = np.zeros(len(frames), bool)
        for a, b in val_seeds:
            is_val |= (seeds >= a) & (seeds < b)
        train_idx, val_idx = np.flatnonzero(~is_val), np.flatnonzero(is_val)
    else:
        train_idx, val_idx = split_by_scene(frames, options.val_fraction, seed=options.seed)
    if options.max_train_frames:
        train_idx = train_idx[:options.max_train_frames]
    S = options.input_size
    state = read_resume(resume_path, resume)
    if state is not None:
        if _fixed(state.get("options", {})) != _fixed(asdict(options)):
            raise ResumeError(f"{resume_path} was trained with other options "
                              f"({state.get('options')})", path=resume_path,
                              reason="other_options")
    init = TubeDetector.load(options.init) if options.init else None
    if init is not None:
        _check_init(init, options)
        anchors = np.array(init.config.anchors)
    elif state is not None:
        anchors = np.array(state["config"]["anchors"])
    else:
        anchors = training_anchors(frames, train_idx, S)
    config = DetectorConfig(width=options.width, input_size=S,
                            anchors=tuple(map(tuple, anchors.tolist())),
                            frame_scale=options.frame_scale)
    torch.manual_seed(options.seed)
    net = TinyYolo(config)
    if init is not None:
        net.load_state_dict(init.net.state_dict())
    opt = torch.optim.Adam(net.parameters(), lr=options.lr, weight_decay=5e-5)
    history: list[dict] = []
    start_epoch = 0
    if state is not None:
        history, start_epoch = restore(state, net, opt)
    steps = math.ceil(len(train_idx) / options.batch_size)
    lr_at = lr_schedule(options.lr, steps * options.epochs, cosine=True, floor=0.02,
                        warmup_steps=min(steps, 300))

    def batch_loss(b: np.ndarray, rng: np.random.Generator):
        x, targets = make_batch(frames, b, S, rng if options.augment else None,
                                mars=options.mars)
        return yolo_loss(net(x), net.anchors, targets)

    def validate_epoch(epoch: int, stats: EpochStats) -> dict:
        val = validate(net, frames, val_idx) if len(val_idx) else {"ap50": float("nan"),
                                                                    "ap50_95": float("nan")}
        return {"epoch": epoch + 1, "train_loss": stats.means["loss"],
                **{f"train_{k}": stats.means[k] for k in ("box", "obj", "cls")},
                "val_ap50": val["ap50"],
                "val_ap50_95": val["ap50_95"], "train_s": round(stats.train_s, 1),
                "frames_per_s": round(stats.n / stats.train_s, 2)}

    def report(rec: dict, best: bool) -> str:
        return (f"epoch {rec['epoch']}: train loss {rec['train_loss']:.3f}  val AP@0.5 "
                f"{rec['val_ap50']:.3f}  AP@[.5:.95] {rec['val_ap50_95']:.3f}  "
                f"({rec['frames_per_s']:.1f} frames/s){'  best' if best else ''}")

    def stop(history: list[dict]) -> str | None:
        if history and history[-1]["epoch"] - _best(history)["epoch"] >= options.patience:
            return f"early stop: no better validation AP@0.5 since epoch {_best(history)['epoch']}"
        if budget_spent(history, options.time_budget_min):
            return (f"stop: the training-time budget of {options.time_budget_min:g} min is "
                    "spent")
        return None

    # A fine-tuned detector has seen its starting point's training scenes too.
    train_seeds = as_ranges(s for a, b in training_seeds(dirs) +
                            (init.train_seeds if init is not None else [])
                            for s in range(a, b))

    def metadata(history: list[dict]) -> dict:
        return {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION,
                "config": config.to_json(), "history": history, "command": command,
                "data": [str(d) for d in dirs], "train_seeds": train_seeds,
                "init": options.init,
                "val_data": [str(d) for d in val_dirs],
                "val_seeds": training_seeds(val_dirs) if val_dirs else [],
                "n_train": int(len(train_idx)),
                "n_val": int(len(val_idx)), "n_parameters": n_parameters(net)}

    return fit(net, opt, train_idx, out=out, resume_path=resume_path, epochs=options.epochs,
               batch_size=options.batch_size, seed=options.seed, lr_at=lr_at,
               batch_loss=batch_loss, validate=validate_epoch,
               best_epoch=lambda history: _best(history)["epoch"], stop=stop,
               metadata=metadata, plot=plot_history, report=report,
               resume_extra=lambda history: {"best": _best(history),
                                             "options": asdict(options)},
               history=history, start_epoch=start_epoch, clip_grad_norm=10.0,
               parts=("box", "obj", "cls"), loss_digits=3, progress=progress)


def _check_init(init: TubeDetector, options: DetectorTrainOptions) -> None:
    """A starting checkpoint must have the network and input scale being trained."""
    cfg = init.config
    for key, have, want in (("width", cfg.width, options.width),
                            ("frame_scale", cfg.frame_scale, options.frame_scale),
                            ("input_size", cfg.input_size, options.input_size)):
        if abs(float(have) - float(want)) > 1e-9:
            raise ParameterError(f"--init {options.init} has {key} {have}, this training "
                                 f"{want}", key=key, value=want, allowed=(have,))


def _best(history: list[dict]) -> dict:
    """The best epoch so far and its validation AP@0.5: the first with the highest; an
    epoch without validation (AP nan) counts as better than any before it."""
    best = {"ap50": -1.0}
    for rec in history:
        if not (rec["val_ap50"] <= best["ap50"]):  # nan counts
            best = {"ap50": rec["val_ap50"] if rec["val_ap50"] == rec["val_ap50"] else -1.0,
                    "epoch": rec["epoch"]}
    return best


def validate(net: TinyYolo, frames: FrameSet, idx: np.ndarray, batch: int = 16) -> dict:
    """COCO AP of ``net`` on frames ``idx`` (at the stored resolution)."""
    det = TubeDetector(net, score_threshold=0.001)
    preds = []
    for k in range(0, len(idx), batch):
        ids = [int(i) for i in idx[k:k + batch]]
        preds += det.detect([frames.arrays["image"][i] for i in ids],
                            scales=frames.network_scales(det.config.frame_scale, ids))
    net.train()
    gts = [frames.boxes(int(i)) for i in idx]
    return coco_ap(gts, preds)


def plot_history(history: list[dict], path: Path) -> None:
    """Loss curves and validation AP per epoch."""
    plt = pyplot()

    ep = [h["epoch"] for h in history]
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.4))
    for k, style in (("train_loss", "o-"), ("train_box", "--"), ("train_obj", "--"),
                     ("train_cls", ":")):
        ax[0].plot(ep, [h[k] for h in history], style, label=k.replace("train_", "train "))
    ax[0].set_xlabel("epoch")
    ax[0].set_ylabel("loss per frame")
    ax[0].set_yscale("log")
    ax[0].legend(fontsize=8)
    ax[1].plot(ep, [h["val_ap50"] for h in history], "o-", label="AP@0.5")
    ax[1].plot(ep, [h["val_ap50_95"] for h in history], "s-", label="AP@[.5:.95]")
    ax[1].set_xlabel("epoch")
    ax[1].set_ylabel("validation AP")
    ax[1].set_ylim(0, 1)
    ax[1].legend()
    fig.suptitle("tube detector")
    save_figure(fig, path)
