"""``fetchbench eval keypoints|compare|detector|pose``: evaluates the estimator's models on
held-out scenes, COCO files and BOP folders (thin wrappers over perception's evaluations)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from fetch_tasks.cli._common import (
    DEFAULT_TRAIN_SCENARIOS,
    add_kinds,
    command_line,
    default_workers,
    scenario_names,
)
from perception.defaults import DETECTOR_THRESHOLD
from sim.errors import FetchbenchError


def add_parser(sub: argparse._SubParsersAction) -> None:
    workers_default = default_workers()
    kinds = add_kinds(sub, "eval", help="evaluate one of the estimator's models on held-out seeds",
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
    k.set_defaults(func=_cmd_eval_keypoints, explain=_explain)
    c = kinds.add_parser(
        "compare", help="several keypoint checkpoints on one held-out set: table + Fig. 7",
        description="Evaluates every --weights on the same held-out crops (rendered as for "
        "`eval keypoints`) and writes comparison.md, eval_REPR-SCHEME.json per model and "
        "fig7_comparison.png (input, true and predicted mask and maps, keypoints).")
    c.add_argument("--weights", type=Path, nargs="+", required=True, help="checkpoints")
    c.add_argument("--out", type=Path, required=True, help="folder for the table and figure")
    _add_heldout_args(c, workers_default)
    c.set_defaults(func=_cmd_eval_compare, explain=_explain)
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
    d.set_defaults(func=_cmd_eval_detector, explain=_explain)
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
    q.set_defaults(func=_cmd_eval_pose, explain=_explain)


def _add_heldout_args(p: argparse.ArgumentParser, workers_default: int,
                      kind: str = "keypoints") -> None:
    """The held-out set options shared by the ``eval`` commands."""
    from sim.seeds import REPORT_SEED

    p.add_argument("--seed", type=int, default=REPORT_SEED,
                   help=f"first held-out seed (default {REPORT_SEED}, the report seeds; "
                   "evaluate on the dev seeds while tuning: `fetchbench seeds`)")
    p.add_argument("--n", type=int, default=10, help="scenes per scenario (default 10)")
    p.add_argument("--scenarios", type=scenario_names, default=list(DEFAULT_TRAIN_SCENARIOS),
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
             wrist_poser=wrist_look_qs, command=command_line())
    return load(data, scenarios=args.scenarios)


def _cmd_eval_keypoints(args: argparse.Namespace) -> int:
    from perception.defaults import KEYPOINT_WEIGHTS
    from perception.keypoints.evaluate import evaluate, format_table
    from perception.keypoints.model import KeypointModel
    from perception.two_stage import crop_pair_pose

    weights = args.weights or KEYPOINT_WEIGHTS
    model = KeypointModel.load(weights)
    report = evaluate(model, _heldout_crops(args, [model]), progress=True,
                      pair_pose=crop_pair_pose)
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
                 wrist_poser=wrist_look_qs, command=command_line(), **opts)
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

        # A threshold out of range raises a ParameterError; explain() adds its flag.
        cfg = TwoStageConfig(detector_weights=str(args.detector_weights or ""),
                             keypoint_weights=str(kp_weights),
                             **({} if args.detector_threshold is None else
                                {"detector_threshold": args.detector_threshold}))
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


def _explain(exc: FetchbenchError, args: argparse.Namespace) -> str | None:
    """Library errors said in the ``eval`` commands' flags (None: the shared message)."""
    from perception.bop import BopSplitError
    from perception.checkpoint import WeightsNotFoundError
    from perception.coco import CocoCategoryError, CocoImageError
    from perception.shards import DatasetOptionsError

    if isinstance(exc, WeightsNotFoundError):
        # eval pose takes both models' weights; the other commands one model's, --weights.
        flag = "--detector-weights" if args.kind == "pose" and exc.what == "detector" \
            else "--weights"
        return f"{exc} or omit {flag} for the shipped ones"
    if isinstance(exc, BopSplitError):
        return f"{exc}; pass --split"
    if isinstance(exc, CocoImageError):
        return (f"{exc.path}: missing or not an image (--images is the folder the file "
                "names are relative to)")
    if isinstance(exc, CocoCategoryError) and exc.category is None:
        return (f"{exc.path} has {len(exc.names)} categories "
                f"({', '.join(map(str, exc.names))}); name the tubes' with --category")
    if isinstance(exc, DatasetOptionsError):  # the held-out scenes' folder
        return (f"{exc.path} holds a dataset made with other options ({exc.found}); "
                "choose another --data")
    return None
