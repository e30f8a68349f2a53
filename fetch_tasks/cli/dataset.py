"""``fetchbench dataset keypoints|detector|export``: renders training data and exports
scenes in the BOP and COCO formats (thin wrappers over perception's generators)."""

from __future__ import annotations

import argparse
from pathlib import Path

from fetch_tasks.cli._common import (
    DEFAULT_TRAIN_SCENARIOS,
    add_kinds,
    command_line,
    default_workers,
    join_and,
    scenario_names,
    seed_range,
    warn_report_seeds,
)
from fetch_tasks.cli.errors import CommandError
from sim.errors import FetchbenchError

SETTING_FLAGS = {"scenarios": "--scenarios", "n_wrist": "--wrist-views", "jitters": "--jitters",
                 "negatives": "--negatives", "cameras": "--cameras",
                 "store_scale": "--store-scale", "split": "--split"}
"""A dataset's settings (``dataset.json``) -> the ``dataset`` flags that set them."""


def add_parser(sub: argparse._SubParsersAction) -> None:
    workers_default = default_workers()
    kinds = add_kinds(sub, "dataset", help="render training data for the estimator's models",
                   description="Renders training data. `dataset keypoints` makes stage-2 "
                   "crops (see perception/shards.py for the folder format).")
    k = kinds.add_parser(
        "keypoints", help="128x128 tube crops with keypoints, masks and poses",
        description="Renders every (scenario, seed) scene, cuts crops around each tube that "
        "is at least 30 % visible in the NavCam pair and in --wrist-views wrist views, with "
        "the true box jittered the way a detector errs, and stores compressed shards plus "
        "manifest.jsonl. Re-running the same command resumes an interrupted generation.")
    k.add_argument("--scenarios", type=scenario_names, default=list(DEFAULT_TRAIN_SCENARIOS),
                   help="scenario names, comma- or space-separated (default: all shipped: "
                   f"{','.join(DEFAULT_TRAIN_SCENARIOS)})")
    k.add_argument("--seeds", type=seed_range, required=True, help="scene seeds A:B (B exclusive)")
    k.add_argument("--out", type=Path, required=True, help="dataset folder (created or resumed)")
    k.add_argument("--wrist-views", type=int, default=4, help="wrist views per scene (default 4)")
    k.add_argument("--jitters", type=int, default=2,
                   help="jittered crops per tube and view (default 2)")
    k.add_argument("--workers", type=int, default=workers_default,
                   help=f"parallel renderer processes (default {workers_default})")
    k.set_defaults(func=_cmd_dataset_keypoints, explain=_explain)
    d = kinds.add_parser(
        "detector", help="full NavCam and wrist frames with visible-part tube boxes",
        description="Renders every (scenario, seed) scene: the NavCam pair, --wrist-views "
        "wrist views at look poses and --negatives tube-free frames (rocks only), resized to "
        "416x312 with each tube's visible-part box; tubes under 30 % visible or under 10 px "
        "are marked ignore. Re-running the same command resumes an interrupted generation.")
    d.add_argument("--scenarios", type=scenario_names, default=list(DEFAULT_TRAIN_SCENARIOS),
                   help="scenario names, comma- or space-separated (default: all shipped)")
    d.add_argument("--seeds", type=seed_range, required=True, help="scene seeds A:B (B exclusive)")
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
    d.set_defaults(func=_cmd_dataset_detector, explain=_explain)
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
    x.add_argument("--scenarios", type=scenario_names, default=list(DEFAULT_TRAIN_SCENARIOS),
                   help="scenario names, comma- or space-separated (default: all shipped)")
    x.add_argument("--seeds", type=seed_range, required=True, help="scene seeds A:B (B exclusive)")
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
    x.set_defaults(func=_cmd_dataset_export, explain=_explain)


def _cmd_dataset_export(args: argparse.Namespace) -> int:
    from fetch_tasks.views import wrist_look_qs

    for flag, value, fmt in (("--split", args.split, "bop"),
                             ("--negatives", args.negatives, "coco"),
                             ("--store-scale", args.store_scale, "coco")):
        if value is not None and fmt != args.fmt:
            raise CommandError(f"{flag} applies to --format {fmt} only")
    warn_report_seeds([(args.seeds.start, args.seeds.stop)], "this dataset")
    common = {"cameras": args.cameras, "wrist_poser": wrist_look_qs,
              "n_wrist": args.wrist_views, "workers": args.workers,
              "command": command_line()}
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
    except ValueError as exc:  # an option the exporter refuses
        raise CommandError(str(exc)) from None
    return 0


def _cmd_dataset_detector(args: argparse.Namespace) -> int:
    from fetch_tasks.views import wrist_look_qs
    from perception.detector.data import generate

    warn_report_seeds([(args.seeds.start, args.seeds.stop)], "this dataset")
    meta = generate(args.scenarios, list(args.seeds), args.out, workers=args.workers,
                    wrist_poser=wrist_look_qs, n_wrist=args.wrist_views,
                    negatives=args.negatives, cameras=args.cameras,
                    store_scale=args.store_scale, command=command_line())
    print(f"{args.out}: {meta['n_frames']} frames (manifest.jsonl)")
    return 0


def _cmd_dataset_keypoints(args: argparse.Namespace) -> int:
    from fetch_tasks.views import wrist_look_qs
    from perception.keypoints.data import generate

    warn_report_seeds([(args.seeds.start, args.seeds.stop)], "this dataset")
    meta = generate(args.scenarios, list(args.seeds), args.out, workers=args.workers,
                    wrist_poser=wrist_look_qs, n_wrist=args.wrist_views,
                    jitters=args.jitters, command=command_line())
    print(f"{args.out}: {meta['n_crops']} crops (manifest.jsonl)")
    return 0


def _explain(exc: FetchbenchError, args: argparse.Namespace) -> str | None:
    """A dataset folder made with other settings: the flags that differ (none when it is
    another kind of dataset, which no flag of this command changes); a worker that died:
    how to go on."""
    from perception.shards import DatasetIncompleteError, DatasetOptionsError

    if isinstance(exc, DatasetIncompleteError):
        return f"{exc}: run the same command again (with --workers 1 to see which scene crashes)"
    if isinstance(exc, DatasetOptionsError):
        differing = [] if "kind" in exc.differing else exc.differing
        flags = [SETTING_FLAGS[k] for k in differing if k in SETTING_FLAGS]
        same = f"resume or extend it with the same {join_and(flags)}, or " if flags else ""
        return (f"{exc.path} holds a dataset made with other options ({exc.found}); "
                f"{same}choose another --out")
    return None
