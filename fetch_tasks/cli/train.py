"""``fetchbench train keypoints|detector``: trains the estimator's models on rendered data
(thin wrappers over perception's training loops)."""

from __future__ import annotations

import argparse
from pathlib import Path

from fetch_tasks.cli._common import add_kinds, command_line, warn_report_seeds
from fetch_tasks.cli.errors import CommandError
from perception.defaults import DETECTOR_WIDTH, KEYPOINT_EPOCHS
from sim.errors import FetchbenchError, ParameterError
from sim.tube import SCHEMES


def add_parser(sub: argparse._SubParsersAction) -> None:
    from perception.keypoints.encodings import MAP_LOSSES, REPRESENTATIONS

    kinds = add_kinds(sub, "train", help="train one of the estimator's models on rendered data",
                   description="Trains a model on the CPU. `train keypoints` trains the "
                   "paper's U-Net (perception/keypoints/train.py has the recipe).")
    k = kinds.add_parser(
        "keypoints", help="the stage-2 keypoint U-Net",
        description="Trains the keypoint U-Net with a progress bar and a validation pass "
        "each epoch (whole scenes held out). Writes CKPT (weights + history) and CKPT's "
        ".png loss curves after every epoch, and CKPT.resume.pt for --resume.")
    k.add_argument("--data", type=Path, nargs="+", required=True,
                   help="dataset folder(s) (dataset keypoints); several are trained on together")
    k.add_argument("--val-data", type=Path, default=None,
                   help="a dataset of development seeds to validate on each epoch (default: "
                   "10%% of the training scenes); with --patience, early stopping on it")
    k.add_argument("--patience", type=int, default=0,
                   help="stop after this many epochs without a lower validation keypoint "
                   "error and keep the best epoch's weights (default 0: off)")
    k.add_argument("--time-budget-min", type=float, default=0.0,
                   help="stop after the epoch that passes this many minutes of training "
                   "(default 0: no limit)")
    k.add_argument("--photometric", choices=("mild", "mars"), default="mild",
                   help="photometric augmentation: mild (gain, tint, contrast, noise; the "
                   "default) or mars (also dust films, low-sun shadows and gamma)")
    k.add_argument("--map-loss", choices=MAP_LOSSES, default="image",
                   help="where the maps' error is counted: image (the whole crop, the "
                   "paper's; the default) or mask (the tube's pixels, PVNet's; masked_color "
                   "only, whose voters are those pixels)")
    k.add_argument("--repr", dest="representation", choices=REPRESENTATIONS, default="color",
                   help="keypoint representation (default: color)")
    k.add_argument("--scheme", choices=SCHEMES, default="axis",
                   help="keypoint scheme (default: axis)")
    k.add_argument("--out", type=Path, required=True, help="checkpoint path (.pt)")
    k.add_argument("--init", type=Path, default=None, metavar="WEIGHTS",
                   help="start from these weights (a keypoint checkpoint of the same --repr, "
                   "--scheme and --width; e.g. perception/weights/keypoints.pt) with a fresh "
                   "optimizer and schedule: fine-tuning (default: a random start)")
    k.add_argument("--epochs", type=int, default=KEYPOINT_EPOCHS,
                   help=f"epochs (default {KEYPOINT_EPOCHS})")
    k.add_argument("--batch-size", type=int, default=32, help="batch size (default 32)")
    k.add_argument("--width", type=float, default=1.0,
                   help="filter multiplier (default 1.0 = the paper's U-Net)")
    k.add_argument("--lr", type=float, default=2e-4,
                   help="Adam learning rate (default 2e-4, the paper's)")
    k.add_argument("--schedule", choices=("constant", "cosine"), default="constant",
                   help="learning-rate schedule (default constant, the paper's; cosine decays "
                   "to 1%% of --lr over the run)")
    k.add_argument("--threads", type=int, default=0, help="torch threads (default: all)")
    k.add_argument("--seed", type=int, default=0, help="initialisation and shuffling seed")
    k.add_argument("--resume", action="store_true", help="continue from CKPT.resume.pt")
    k.add_argument("--force", action="store_true", help="overwrite an existing CKPT")
    k.set_defaults(func=_cmd_train_keypoints, explain=_explain)
    d = kinds.add_parser(
        "detector", help="the stage-1 tube detector (YOLOv3-tiny shaped), from scratch",
        description="Trains the detector with a progress bar, augmentation and COCO AP on "
        "held-out scenes each epoch; keeps the best epoch in CKPT (plus CKPT's .png curves), "
        "the latest state in CKPT.resume.pt for --resume, and stops early after --patience "
        "epochs without a better validation AP@0.5.")
    d.add_argument("--data", type=Path, nargs="+", required=True,
                   help="dataset folder(s) (dataset detector); several are trained on together")
    d.add_argument("--val-data", type=Path, nargs="+", default=None,
                   help="dataset folder(s) of development seeds to validate on each epoch "
                   "(default: 10%% of the training scenes)")
    d.add_argument("--out", type=Path, required=True, help="checkpoint path (.pt)")
    d.add_argument("--epochs", type=int, default=30, help="epochs at most (default 30)")
    d.add_argument("--patience", type=int, default=8,
                   help="early stop after this many epochs without a better AP@0.5 (default 8)")
    d.add_argument("--batch-size", type=int, default=16, help="batch size (default 16)")
    d.add_argument("--width", type=float, default=DETECTOR_WIDTH,
                   help=f"filter multiplier (default {DETECTOR_WIDTH:g}; 1.0 = the paper's)")
    d.add_argument("--input-size", type=int, default=416,
                   help="network input side in px, a multiple of 32 (default 416, the paper's)")
    d.add_argument("--frame-scale", type=float, default=0.0,
                   help="run frames resized by this factor instead of letterboxed to "
                   "--input-size (0.65: NavCam at 832 x 640, wrist at 416 x 320; frames stored "
                   "at another scale are skipped); default 0 = letterbox, the paper's")
    d.add_argument("--lr", type=float, default=1e-3, help="peak Adam learning rate (1e-3)")
    d.add_argument("--mars-augment", action="store_true",
                   help="also film the tubes with dust and cast shadows (the hard scenarios)")
    d.add_argument("--time-budget-min", type=float, default=0.0,
                   help="stop after the epoch that passes this many minutes of training "
                   "(default 0: no limit)")
    d.add_argument("--threads", type=int, default=0, help="torch threads (default: all)")
    d.add_argument("--seed", type=int, default=0, help="initialisation and shuffling seed")
    d.add_argument("--init", type=Path, default=None, metavar="CKPT",
                   help="fine-tune: start from this detector checkpoint's weights and "
                        "anchors (its width, --input-size and --frame-scale must match)")
    d.add_argument("--resume", action="store_true", help="continue from CKPT.resume.pt")
    d.add_argument("--force", action="store_true", help="overwrite an existing CKPT")
    d.set_defaults(func=_cmd_train_detector, explain=_explain)


def _warn_data_seeds(folders: list[Path], what: str) -> None:
    from perception.shards import seed_ranges

    warn_report_seeds([r for f in folders for r in seed_ranges(f)], what)


def _refuse_existing(args: argparse.Namespace) -> None:
    if args.out.exists() and not (args.resume or args.force):
        raise CommandError(f"{args.out} exists; pass --resume to continue it or --force to "
                           "start over")


def _cmd_train_detector(args: argparse.Namespace) -> int:
    from perception.detector.train import DetectorTrainOptions, train

    _refuse_existing(args)
    try:
        opts = DetectorTrainOptions(width=args.width, input_size=args.input_size,
                                    epochs=args.epochs, batch_size=args.batch_size, lr=args.lr,
                                    patience=args.patience, seed=args.seed, threads=args.threads,
                                    frame_scale=args.frame_scale, mars=args.mars_augment,
                                    time_budget_min=args.time_budget_min,
                                    init=str(args.init) if args.init else "")
        from perception.detector.model import DetectorConfig

        DetectorConfig(width=args.width, input_size=args.input_size)
    except ValueError as exc:  # a --width or --input-size the network cannot have
        raise CommandError(str(exc)) from None
    _warn_data_seeds(args.data, "this training")
    if args.val_data:
        _warn_data_seeds(args.val_data, "this training's validation")
    data = args.data[0] if len(args.data) == 1 else args.data
    history = train(data, args.out, opts, val_data=args.val_data, resume=args.resume,
                    command=command_line())
    best = max(history, key=lambda h: h["val_ap50"]) if history else {}
    print(f"{args.out}: {len(history)} epochs; best validation AP@0.5 "
          f"{best.get('val_ap50', float('nan')):.3f} (epoch {best.get('epoch')}); "
          f"curves in {args.out.with_suffix('.png')}")
    return 0


def _cmd_train_keypoints(args: argparse.Namespace) -> int:
    from perception.keypoints.train import TrainOptions, train

    _refuse_existing(args)
    _warn_data_seeds(args.data, "this training")
    if args.val_data is not None:
        _warn_data_seeds([args.val_data], "this training's validation")
    opts = TrainOptions(representation=args.representation, scheme=args.scheme,
                        width=args.width, epochs=args.epochs, batch_size=args.batch_size,
                        lr=args.lr, seed=args.seed, threads=args.threads,
                        schedule=args.schedule, patience=args.patience,
                        time_budget_min=args.time_budget_min, photometric=args.photometric,
                        init=str(args.init) if args.init else "", map_loss=args.map_loss)
    data = args.data[0] if len(args.data) == 1 else args.data
    history = train(data, args.out, opts, val_data=args.val_data, resume=args.resume,
                    command=command_line())
    last = history[-1] if history else {}
    print(f"{args.out}: {len(history)} epochs; validation keypoint error "
          f"{last.get('val_keypoint_error_px_median', float('nan')):.2f} px (median); "
          f"curves in {args.out.with_suffix('.png')}")
    return 0


def _explain(exc: FetchbenchError, args: argparse.Namespace) -> str | None:
    """A training folder that is no dataset, or frames at another scale: the commands
    that make the right ones."""
    from perception.shards import NoDatasetError

    if isinstance(exc, NoDatasetError):
        return f"{exc}; make one with `fetchbench dataset {exc.kind} --out {exc.path}`"
    if isinstance(exc, ParameterError) and exc.key == "frame_scale":
        return (f"{exc}; render frames at that scale with `fetchbench dataset detector "
                f"--store-scale {exc.value:g}`")
    return None
