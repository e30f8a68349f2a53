"""``fetchbench dataset|train|eval keypoints``: thin wrappers over perception's library code."""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

from perception.defaults import DETECTOR_THRESHOLD, DETECTOR_WIDTH, KEYPOINT_EPOCHS

DEFAULT_TRAIN_SCENARIOS = ("nominal", "low_sun", "dusty", "occluded", "multi_tube", "high_mast")


def _seeds(text: str) -> range:
    from perception.shards import parse_seeds

    try:
        return parse_seeds(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _scenarios(text: str) -> list[str]:
    names = [s for s in text.replace(",", " ").split() if s]
    if not names:
        raise argparse.ArgumentTypeError("give at least one scenario")
    return names


def _command_line() -> str:
    return "fetchbench " + " ".join(shlex.quote(a) for a in sys.argv[1:])


def _kinds(sub: argparse._SubParsersAction, name: str, help: str,
           description: str) -> argparse._SubParsersAction:
    """A ``fetchbench NAME KIND`` group (``KIND`` required)."""
    p = sub.add_parser(name, help=help, description=description)
    kinds = p.add_subparsers(dest="kind", metavar="KIND")
    kinds.required = True
    return kinds


def _warn_report_seeds(seed_ranges, what: str) -> None:
    """A warning on stderr when a dataset or training command touches the report seeds."""
    from sim.seeds import report_seed_warning

    text = report_seed_warning([(int(a), int(b)) for a, b in seed_ranges], what)
    if text:
        print(text, file=sys.stderr)


def _add_heldout_args(p: argparse.ArgumentParser, workers_default: int,
                      kind: str = "keypoints") -> None:
    """The held-out set options shared by the ``eval`` commands."""
    from sim.seeds import REPORT_SEED

    p.add_argument("--seed", type=int, default=REPORT_SEED,
                   help=f"first held-out seed (default {REPORT_SEED}, the report seeds; "
                   "evaluate on the dev seeds while tuning: `fetchbench seeds`)")
    p.add_argument("--n", type=int, default=10, help="scenes per scenario (default 10)")
    p.add_argument("--scenarios", type=_scenarios, default=list(DEFAULT_TRAIN_SCENARIOS),
                   help="scenarios (default: all shipped)")
    p.add_argument("--data", type=Path, default=None,
                   help=f"where the held-out {'crops' if kind == 'keypoints' else 'frames'} "
                   f"are rendered / cached (default: out/eval-{kind}-S-N)")
    p.add_argument("--workers", type=int, default=workers_default,
                   help=f"renderer processes (default {workers_default})")


def _heldout_crops(args: argparse.Namespace, models: list) -> object:
    """Renders (or reuses) the held-out crops of ``args``; warns if they overlap training."""
    from fetch_tasks.views import wrist_look_qs
    from perception.keypoints.data import generate, load

    seeds = range(args.seed, args.seed + args.n)
    for model in models:
        _warn_overlap(model.train_seeds, seeds)
    data = args.data or Path(f"out/eval-keypoints-{args.seed}-{args.n}")
    generate(args.scenarios, list(seeds), data, workers=args.workers,
             wrist_poser=wrist_look_qs, command=_command_line())
    return load(data, scenarios=args.scenarios)


def add_dataset(sub: argparse._SubParsersAction, workers_default: int) -> None:
    kinds = _kinds(sub, "dataset", help="render training data for the estimator's models",
                   description="Renders training data. `dataset keypoints` makes stage-2 "
                   "crops (see perception/shards.py for the folder format).")
    k = kinds.add_parser(
        "keypoints", help="128x128 tube crops with keypoints, masks and poses",
        description="Renders every (scenario, seed) scene, cuts crops around each tube that "
        "is at least 30%% visible in the NavCam pair and in --wrist-views wrist views, with "
        "the true box jittered the way a detector errs, and stores compressed shards plus "
        "manifest.jsonl. Re-running the same command resumes an interrupted generation.")
    k.add_argument("--scenarios", type=_scenarios, default=list(DEFAULT_TRAIN_SCENARIOS),
                   help="scenario names, comma- or space-separated (default: all shipped: "
                   f"{','.join(DEFAULT_TRAIN_SCENARIOS)})")
    k.add_argument("--seeds", type=_seeds, required=True, help="scene seeds A:B (B exclusive)")
    k.add_argument("--out", type=Path, required=True, help="dataset folder (created or resumed)")
    k.add_argument("--wrist-views", type=int, default=4, help="wrist views per scene (default 4)")
    k.add_argument("--jitters", type=int, default=2,
                   help="jittered crops per tube and view (default 2)")
    k.add_argument("--workers", type=int, default=workers_default,
                   help=f"parallel renderer processes (default {workers_default})")
    k.set_defaults(func=_cmd_dataset_keypoints)
    d = kinds.add_parser(
        "detector", help="full NavCam and wrist frames with visible-part tube boxes",
        description="Renders every (scenario, seed) scene: the NavCam pair, --wrist-views "
        "wrist views at look poses and --negatives tube-free frames (rocks only), resized to "
        "416x312 with each tube's visible-part box; tubes under 30%% visible or under 10 px "
        "are marked ignore. Re-running the same command resumes an interrupted generation.")
    d.add_argument("--scenarios", type=_scenarios, default=list(DEFAULT_TRAIN_SCENARIOS),
                   help="scenario names, comma- or space-separated (default: all shipped)")
    d.add_argument("--seeds", type=_seeds, required=True, help="scene seeds A:B (B exclusive)")
    d.add_argument("--out", type=Path, required=True, help="dataset folder (created or resumed)")
    d.add_argument("--wrist-views", type=int, default=4, help="wrist views per scene (default 4)")
    d.add_argument("--negatives", type=int, default=2, choices=(0, 1, 2),
                   help="tube-free frames per scene (default 2: NavCam left and a wrist view)")
    d.add_argument("--cameras", choices=("all", "navcam", "wrist"), default="all",
                   help="which cameras' frames (default all)")
    d.add_argument("--store-scale", type=float, default=0.0,
                   help="stored pixels per camera pixel (default 0: every frame 416 px "
                   "wide; 0.65 keeps NavCam tubes twice as large, at 832 x 624)")
    d.add_argument("--workers", type=int, default=workers_default,
                   help=f"parallel renderer processes (default {workers_default})")
    d.set_defaults(func=_cmd_dataset_detector)
    x = kinds.add_parser(
        "export", help="rendered scenes in the BOP (poses) or COCO (detector) format",
        description="Renders every (scenario, seed) scene for other tools. --format bop: the "
        "BOP-scenewise layout (rgb, 16-bit depth, masks, scene_camera/gt/gt_info.json, the "
        "tube model in mm with its continuous symmetry; the views of `dataset keypoints`). "
        "--format coco: images and annotations/instances.json (boxes, RLE masks, iscrowd "
        "for the tubes the detector ignores; the frames of `dataset detector`). Re-running "
        "the same command resumes; docs/bop_coco.md describes both.")
    x.add_argument("--format", dest="fmt", choices=("bop", "coco"), required=True,
                   help="bop (6D poses) or coco (detector boxes and masks)")
    x.add_argument("--scenarios", type=_scenarios, default=list(DEFAULT_TRAIN_SCENARIOS),
                   help="scenario names, comma- or space-separated (default: all shipped)")
    x.add_argument("--seeds", type=_seeds, required=True, help="scene seeds A:B (B exclusive)")
    x.add_argument("--out", type=Path, required=True, help="export folder (created or resumed)")
    x.add_argument("--cameras", choices=("all", "navcam", "wrist"), default="all",
                   help="which cameras' frames (default all)")
    x.add_argument("--wrist-views", type=int, default=4, help="wrist views per scene (default 4)")
    x.add_argument("--split", default=None,
                   help="bop: the split folder (default test)")
    x.add_argument("--negatives", type=int, default=None, choices=(0, 1, 2),
                   help="coco: tube-free frames per scene (default 2)")
    x.add_argument("--store-scale", type=float, default=None,
                   help="coco: stored pixels per camera pixel (default 1: full resolution; "
                   "0.65 gives the frames `eval detector` renders for the shipped detector)")
    x.add_argument("--workers", type=int, default=workers_default,
                   help=f"parallel renderer processes (default {workers_default})")
    x.set_defaults(func=_cmd_dataset_export)


def _cmd_dataset_export(args: argparse.Namespace) -> int:
    from fetch_tasks.views import wrist_look_qs
    from sim.errors import FetchbenchError

    for flag, value, fmt in (("--split", args.split, "bop"),
                             ("--negatives", args.negatives, "coco"),
                             ("--store-scale", args.store_scale, "coco")):
        if value is not None and fmt != args.fmt:
            raise FetchbenchError(f"{flag} applies to --format {fmt} only")
    _warn_report_seeds([(args.seeds.start, args.seeds.stop)], "this dataset")
    common = {"cameras": args.cameras, "wrist_poser": wrist_look_qs,
              "n_wrist": args.wrist_views, "workers": args.workers,
              "command": _command_line()}
    try:
        if args.fmt == "bop":
            from perception.bop import export

            meta = export(args.scenarios, list(args.seeds), args.out,
                          split=args.split or "test", **common)
            print(f"{args.out}: {meta['n_images']} images in {args.out}/{meta['split']}/ "
                  f"(BOP; models in {args.out}/models)")
        else:
            from perception.coco import ANNOTATIONS, export

            meta = export(args.scenarios, list(args.seeds), args.out,
                          negatives=2 if args.negatives is None else args.negatives,
                          store_scale=1.0 if args.store_scale is None else args.store_scale,
                          **common)
            print(f"{args.out}: {meta['n_images']} images, {meta['n_annotations']} tubes "
                  f"({args.out}/{ANNOTATIONS})")
    except ValueError as exc:
        raise SystemExit(f"fetchbench dataset export: {exc}") from None
    return 0


def _cmd_dataset_detector(args: argparse.Namespace) -> int:
    from fetch_tasks.views import wrist_look_qs
    from perception.detector.data import generate

    _warn_report_seeds([(args.seeds.start, args.seeds.stop)], "this dataset")
    meta = generate(args.scenarios, list(args.seeds), args.out, workers=args.workers,
                    wrist_poser=wrist_look_qs, n_wrist=args.wrist_views,
                    negatives=args.negatives, cameras=args.cameras,
                    store_scale=args.store_scale, command=_command_line())
    print(f"{args.out}: {meta['n_frames']} frames (manifest.jsonl)")
    return 0


def _cmd_dataset_keypoints(args: argparse.Namespace) -> int:
    from fetch_tasks.views import wrist_look_qs
    from perception.keypoints.data import generate

    _warn_report_seeds([(args.seeds.start, args.seeds.stop)], "this dataset")
    meta = generate(args.scenarios, list(args.seeds), args.out, workers=args.workers,
                    wrist_poser=wrist_look_qs, n_wrist=args.wrist_views,
                    jitters=args.jitters, command=_command_line())
    print(f"{args.out}: {meta['n_crops']} crops (manifest.jsonl)")
    return 0


def add_train(sub: argparse._SubParsersAction) -> None:
    from perception.keypoints.encodings import REPRESENTATIONS
    from sim.tube import SCHEMES

    kinds = _kinds(sub, "train", help="train one of the estimator's models on rendered data",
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
    k.add_argument("--repr", dest="representation", choices=REPRESENTATIONS, default="color",
                   help="keypoint representation (default: color)")
    k.add_argument("--scheme", choices=SCHEMES, default="axis",
                   help="keypoint scheme (default: axis)")
    k.add_argument("--out", type=Path, required=True, help="checkpoint path (.pt)")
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
    k.set_defaults(func=_cmd_train_keypoints)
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
    d.add_argument("--resume", action="store_true", help="continue from CKPT.resume.pt")
    d.add_argument("--force", action="store_true", help="overwrite an existing CKPT")
    d.set_defaults(func=_cmd_train_detector)


def _warn_data_seeds(folders: list[Path], what: str) -> None:
    from perception.shards import seed_ranges

    _warn_report_seeds([r for f in folders for r in seed_ranges(f)], what)


def _refuse_existing(args: argparse.Namespace) -> None:
    from sim.errors import FetchbenchError

    if args.out.exists() and not (args.resume or args.force):
        raise FetchbenchError(f"{args.out} exists; pass --resume to continue it or --force to "
                              "start over")


def _cmd_train_detector(args: argparse.Namespace) -> int:
    from perception.detector.train import DetectorTrainOptions, train

    _refuse_existing(args)
    try:
        opts = DetectorTrainOptions(width=args.width, input_size=args.input_size,
                                    epochs=args.epochs, batch_size=args.batch_size, lr=args.lr,
                                    patience=args.patience, seed=args.seed, threads=args.threads,
                                    frame_scale=args.frame_scale, mars=args.mars_augment,
                                    time_budget_min=args.time_budget_min)
        from perception.detector.model import DetectorConfig

        DetectorConfig(width=args.width, input_size=args.input_size)
    except ValueError as exc:
        raise SystemExit(f"fetchbench train detector: {exc}") from None
    _warn_data_seeds(args.data, "this training")
    if args.val_data:
        _warn_data_seeds(args.val_data, "this training's validation")
    data = args.data[0] if len(args.data) == 1 else args.data
    history = train(data, args.out, opts, val_data=args.val_data, resume=args.resume,
                    command=_command_line())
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
                        time_budget_min=args.time_budget_min, photometric=args.photometric)
    data = args.data[0] if len(args.data) == 1 else args.data
    history = train(data, args.out, opts, val_data=args.val_data, resume=args.resume,
                    command=_command_line())
    last = history[-1] if history else {}
    print(f"{args.out}: {len(history)} epochs; validation keypoint error "
          f"{last.get('val_keypoint_error_px_median', float('nan')):.2f} px (median); "
          f"curves in {args.out.with_suffix('.png')}")
    return 0


def add_eval(sub: argparse._SubParsersAction, workers_default: int) -> None:
    kinds = _kinds(sub, "eval", help="evaluate one of the estimator's models on held-out seeds",
                   description="Evaluates a model on scenes the training never saw.")
    k = kinds.add_parser(
        "keypoints", help="keypoint errors and the PnP / stereo pose they give",
        description="Renders N scenes per scenario from seed S (cached in --data), runs the "
        "U-Net on crops around the true boxes jittered like a detector's, decodes keypoints, "
        "solves PnP (wrist, each NavCam) and stereo (NavCam pair), and reports keypoint "
        "errors, PCK, position / axis errors, flip rate, ADD-S and MSSD by camera and scenario.")
    k.add_argument("--weights", type=Path, default=None,
                   help="checkpoint (default: the shipped perception/weights/keypoints.pt)")
    _add_heldout_args(k, workers_default)
    k.add_argument("--json", type=Path, default=None, help="write the report here")
    k.set_defaults(func=_cmd_eval_keypoints)
    c = kinds.add_parser(
        "compare", help="several keypoint checkpoints on one held-out set: table + Fig. 7",
        description="Evaluates every --weights on the same held-out crops (rendered as for "
        "`eval keypoints`) and writes comparison.md, eval_REPR-SCHEME.json per model and "
        "fig7_comparison.png (input, true and predicted mask and maps, keypoints).")
    c.add_argument("--weights", type=Path, nargs="+", required=True, help="checkpoints")
    c.add_argument("--out", type=Path, required=True, help="folder for the table and figure")
    _add_heldout_args(c, workers_default)
    c.set_defaults(func=_cmd_eval_compare)
    d = kinds.add_parser(
        "detector", help="COCO AP of the tube detector on held-out frames",
        description="Renders N scenes per scenario from seed S (NavCam pair, wrist views, "
        "rock-only frames; cached in --data), runs the detector and reports COCO AP@0.5 and "
        "AP@[.5:.95] overall, per scenario and camera, recall by visible fraction and "
        "distance, false positives per rock-only frame, and a precision-recall curve PNG.")
    d.add_argument("--weights", type=Path, default=None,
                   help="checkpoint (default: the shipped perception/weights/detector.pt)")
    _add_heldout_args(d, workers_default, "detector")
    d.add_argument("--threshold", type=float, default=None,
                   help="operating score threshold for recall / false positives "
                   f"(default: the detector's, {DETECTOR_THRESHOLD:g})")
    d.add_argument("--json", type=Path, default=None, help="write the report here")
    d.add_argument("--pr", type=Path, default=None,
                   help="precision-recall PNG (default: next to --json, else none)")
    d.add_argument("--coco", type=Path, default=None, metavar="ANNOTATIONS.json",
                   help="evaluate on a COCO instances file instead of rendered scenes (a "
                   "`dataset export --format coco`, or anyone's images; --seed, --n, "
                   "--scenarios and --data are then unused)")
    d.add_argument("--images", type=Path, default=None,
                   help="with --coco: the folder its file names are relative to (default: "
                   "the images/ folder beside the annotations/ folder)")
    d.add_argument("--category", default=None,
                   help="with --coco: the tubes' category id or name (default sample_tube, "
                   "or the file's only category)")
    d.set_defaults(func=_cmd_eval_detector)
    q = kinds.add_parser(
        "pose", help="the pose estimator on a BOP folder: BOP's recalls (MSSD, MSPD, ADD-S)",
        description="Reads a BOP folder (a `dataset export --format bop`, or anyone's "
        "images with cam_K and annotated poses) and runs the shipped estimator on its "
        "images: --boxes detector (default) runs it whole, each image alone or each NavCam "
        "pair together, and scores every image by BOP's protocol (recall of ADD-S < 0.1 d, "
        "average recalls over MSSD 0.05-0.5 d and MSPD 5-50 px, with the tube's continuous "
        "symmetry); --boxes truth crops around the true visible boxes and reports what "
        "`eval keypoints` does. Prints a table; --json writes the report and a recall-curve "
        "PNG beside it.")
    q.add_argument("--bop", type=Path, required=True, metavar="DIR", help="the BOP folder")
    q.add_argument("--split", default="test", help="its split folder (default test)")
    q.add_argument("--boxes", choices=("detector", "truth"), default="detector",
                   help="detector: the whole estimator (default); truth: stage 2 and PnP on "
                   "crops around the true visible boxes")
    q.add_argument("--weights", type=Path, default=None,
                   help="keypoint checkpoint (default: the shipped perception/weights/"
                   "keypoints.pt)")
    q.add_argument("--detector-weights", type=Path, default=None,
                   help="detector checkpoint (default: the shipped one)")
    q.add_argument("--detector-threshold", type=float, default=None,
                   help=f"minimum detection score (default {DETECTOR_THRESHOLD:g})")
    q.add_argument("--no-stereo", action="store_true",
                   help="run each NavCam image alone, as a single-view BOP method would")
    q.add_argument("--json", type=Path, default=None, help="write the report here")
    q.add_argument("--figure", type=Path, default=None,
                   help="recall-curve PNG (default: next to --json, else none)")
    q.set_defaults(func=_cmd_eval_pose)


def _cmd_eval_keypoints(args: argparse.Namespace) -> int:
    from perception.defaults import KEYPOINT_WEIGHTS
    from perception.keypoints.evaluate import evaluate, format_table
    from perception.keypoints.model import KeypointModel

    weights = args.weights or KEYPOINT_WEIGHTS
    model = KeypointModel.load(weights)
    report = evaluate(model, _heldout_crops(args, [model]), progress=True)
    report["weights"] = str(weights)
    report["seeds"] = [args.seed, args.seed + args.n]
    print(format_table(report))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=1))
        print(f"wrote {args.json}")
    return 0


def _cmd_eval_detector(args: argparse.Namespace) -> int:
    from fetch_tasks.views import wrist_look_qs
    from perception.defaults import DETECTOR_WEIGHTS
    from perception.detector.data import generate, load
    from perception.detector.evaluate import evaluate
    from perception.detector.model import TubeDetector

    weights = args.weights or DETECTOR_WEIGHTS
    kwargs = {} if args.threshold is None else {"score_threshold": args.threshold}
    detector = TubeDetector.load(weights, **kwargs)
    if args.coco is not None:
        from perception.coco import load_frames, seed_ranges

        images = args.images or args.coco.parent.parent / "images"
        frames = load_frames(args.coco, images, category=args.category)
        _warn_overlap_ranges(detector.train_seeds, seed_ranges(frames))
        report = evaluate(detector, frames, progress=True)
        report = {"weights": str(weights), "annotations": str(args.coco), **report}
        _write_detector_report(args, detector, frames, report)
        return 0
    seeds = range(args.seed, args.seed + args.n)
    _warn_overlap(detector.train_seeds, seeds)
    fs = detector.config.frame_scale
    suffix = f"-x{fs:g}" if fs else ""
    data = args.data or Path(f"out/eval-detector-{args.seed}-{args.n}{suffix}")
    if fs:  # NavCam frames at the detector's scale, wrist frames (416 px) beside them
        folders = [(data / "wrist", {"cameras": "wrist"}),
                   (data / f"navcam-x{fs:g}", {"cameras": "navcam", "store_scale": fs})]
    else:
        folders = [(data, {})]
    for folder, opts in folders:
        generate(args.scenarios, list(seeds), folder, workers=args.workers,
                 wrist_poser=wrist_look_qs, command=_command_line(), **opts)
    frames = load([f for f, _ in folders], scenarios=args.scenarios)
    report = evaluate(detector, frames, progress=True)
    report = {"weights": str(weights), "seeds": [seeds.start, seeds.stop], **report}
    _write_detector_report(args, detector, frames, report)
    return 0


def _write_detector_report(args: argparse.Namespace, detector, frames, report: dict) -> None:
    """The table, --json and the precision-recall and example figures of `eval detector`."""
    from perception.detector.evaluate import (
        format_table,
        pick_examples,
        plot_examples,
        plot_pr,
        write_json,
    )

    print(format_table(report))
    if args.json:
        write_json(report, args.json)
        print(f"wrote {args.json}")
    pr = args.pr or (args.json.with_suffix(".png") if args.json else None)
    if pr:
        plot_pr(report, pr)
        examples = pr.with_name(pr.stem + "_examples.png")
        plot_examples(detector, frames, pick_examples(frames), examples)
        print(f"wrote {pr} and {examples}")


def _cmd_eval_pose(args: argparse.Namespace) -> int:
    from perception import bop, bop_eval
    from perception.defaults import KEYPOINT_WEIGHTS
    from perception.keypoints.model import KeypointModel

    images = bop.read_split(args.bop, args.split)
    kp_weights = args.weights or KEYPOINT_WEIGHTS
    model = KeypointModel.load(kp_weights)
    _check_model_size(args.bop, model.geometry)
    seeds = bop.seed_ranges(images)
    _warn_overlap_ranges(model.train_seeds, seeds)
    head = {"bop": str(args.bop), "split": args.split, "keypoint_weights": str(kp_weights),
            "seeds": seeds}
    if args.boxes == "truth":
        from perception.keypoints.evaluate import evaluate, format_table

        crops = bop_eval.crops_from_bop(images, model.geometry)
        report = {**head, "boxes": "truth", **evaluate(model, crops, progress=True)}
        table = format_table(report)
    else:
        from perception.two_stage import TwoStageConfig, TwoStageEstimator

        try:
            cfg = TwoStageConfig(detector_weights=str(args.detector_weights or ""),
                                 keypoint_weights=str(kp_weights),
                                 **({} if args.detector_threshold is None else
                                    {"detector_threshold": args.detector_threshold}))
        except ValueError as exc:
            raise SystemExit(f"fetchbench eval pose: --detector-threshold: {exc}") from None
        estimator = TwoStageEstimator.from_config(cfg)
        _warn_overlap_ranges(estimator.detector.train_seeds, seeds)
        report = {**head, "detector_weights": str(args.detector_weights or "shipped"),
                  **bop_eval.evaluate_estimator(estimator, images, geometry=model.geometry,
                                                stereo=not args.no_stereo, progress=True)}
        table = bop_eval.format_table(report)
    print(table)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=1) + "\n")
        print(f"wrote {args.json}")
    figure = args.figure or (args.json.with_suffix(".png") if args.json else None)
    if figure:
        figure.parent.mkdir(parents=True, exist_ok=True)
        bop_eval.plot_recalls(report, figure, title=f"{args.bop.name}/{args.split}: tube pose "
                              f"recall (boxes: {args.boxes}), BOP thresholds")
        print(f"wrote {figure}")
    return 0


def _check_model_size(root: Path, geometry) -> None:
    """Warns when the folder's object is not the tube the estimator knows (its diameter)."""
    from perception import bop

    try:
        d_mm = float(bop.read_model_info(root)["diameter"])
    except bop.BopError:
        return  # no models_info.json: scored against fetchbench's tube model
    ours = bop.models_info(geometry)["diameter"]
    if abs(d_mm / ours - 1) > 0.01:
        print(f"warning: {root}'s object {bop.OBJ_ID} is {d_mm:.1f} mm across, fetchbench's "
              f"tube {ours:.1f} mm; the errors are scored against fetchbench's tube model",
              file=sys.stderr)


def _cmd_eval_compare(args: argparse.Namespace) -> int:
    from perception.keypoints.compare import compare, table_markdown
    from perception.keypoints.model import KeypointModel

    models = [KeypointModel.load(w) for w in args.weights]
    reports = compare(models, _heldout_crops(args, models), args.out)
    print(table_markdown(reports), end="")
    print(f"wrote {args.out}/comparison.md and {args.out}/fig7_comparison.png")
    return 0


def _warn_overlap_ranges(train_seeds: list[list[int]], ranges: list[list[int]]) -> None:
    for a, b in ranges:
        _warn_overlap(train_seeds, range(a, b))


def _warn_overlap(train_seeds: list[list[int]], seeds: range) -> None:
    for a, b in train_seeds:
        if max(a, seeds.start) < min(b, seeds.stop):
            print(f"warning: seeds {seeds.start}:{seeds.stop} overlap the training seeds "
                  f"{a}:{b} of these weights; the numbers are not held-out", file=sys.stderr)


def add_all(sub: argparse._SubParsersAction, workers_default: int) -> None:
    add_dataset(sub, workers_default)
    add_train(sub)
    add_eval(sub, workers_default)
