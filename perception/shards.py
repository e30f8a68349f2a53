"""Sharded rendered datasets, the machinery both models' data share: the folder format,
resumable parallel generation, loading, seed ranges and scene splits.

A dataset folder holds::

    dataset.json            what was asked for (kind, scenarios, seeds, settings, format)
    shards/NAME.npz         compressed arrays of one chunk of scenes
    shards/NAME.jsonl       one line per record
    manifest.jsonl          all shards' lines, written when generation completes

A chunk is a few consecutive seeds of one scenario; a chunk whose shard exists
is skipped, so an interrupted generation resumes where it stopped. Shards are
written to a temporary name and renamed, so a killed run never leaves half a
shard behind. What a record holds is the kind's: crops
(:mod:`perception.keypoints.data`) or frames (:mod:`perception.detector.data`).

With several workers the chunks render in :func:`sim.workers.run_in_workers`' processes,
the pool ``fetchbench run`` uses: Ctrl-C stops them at once, and a worker that dies
(killed, out of memory) stops the generation with a :class:`DatasetIncompleteError`
naming the chunks that did not finish. Either way the finished shards stay, and the
same generation again renders only the rest.
"""

from __future__ import annotations

import json
import os
import warnings
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from sim.errors import FetchbenchError
from sim.render import Renderer
from sim.scenario import load_scenario
from sim.workers import WorkerDiedError, run_in_workers

FORMAT_VERSION = 1
SCENES_PER_SHARD = 4
MIN_VISIBLE_FRACTION = 0.3
"""Tubes less visible than this are not taught (keypoint crops) or are ignored (detector)."""
MIN_BOX_PX = 10
"""Nor are tubes whose visible box is smaller than this (full-resolution pixels)."""

WristPoser = Callable[..., list]
"""``(world, rng, n) -> list of arm joint vectors`` placing the wrist camera over tubes."""


class DatasetError(FetchbenchError):
    """A dataset folder is missing, incomplete or corrupt."""


class DatasetOptionsError(DatasetError):
    """A dataset folder was made with other settings than a generation asks for.

    Attributes:
        path: the folder.
        found: its settings (``dataset.json``'s, with the defaults of older formats).
        asked: the same keys, as asked for now.
    """

    def __init__(self, message: str, *, path=None, found=None, asked=None) -> None:
        super().__init__(message)
        self.path, self.found, self.asked = path, dict(found or {}), dict(asked or {})

    @property
    def differing(self) -> list[str]:
        """The settings that differ, in ``found``'s order."""
        return [k for k in self.found if self.found[k] != self.asked.get(k)]


class NoDatasetError(DatasetError):
    """A folder is not a dataset at all (it has no ``dataset.json``).

    Attributes:
        path: the folder.
        kind: the kind of dataset asked for (``"keypoints"``, ``"detector"``, ...).
    """

    def __init__(self, message: str, *, path=None, kind: str = "") -> None:
        super().__init__(message)
        self.path, self.kind = path, kind


class DatasetIncompleteError(DatasetError):
    """A worker process died while a dataset was generated; the shards that finished are
    on disk, and generating the same dataset again renders the rest.

    Attributes:
        path: the dataset folder.
        unfinished: the names of the chunks that have no shard yet.
    """

    def __init__(self, message: str, *, path=None, unfinished=()) -> None:
        super().__init__(message)
        self.path, self.unfinished = path, tuple(unfinished)


@dataclass(frozen=True)
class Chunk:
    scenario: str
    seeds: tuple[int, ...]

    @property
    def name(self) -> str:
        return f"{self.scenario}-{self.seeds[0]:07d}-{self.seeds[-1]:07d}"


def plan_chunks(scenarios: Sequence[str], seeds: Iterable[int],
                per_shard: int | None = None) -> list[Chunk]:
    per_shard = per_shard or SCENES_PER_SHARD
    seeds = list(seeds)
    chunks = []
    for name in scenarios:
        for i in range(0, len(seeds), per_shard):
            chunks.append(Chunk(name, tuple(seeds[i:i + per_shard])))
    return chunks


def parse_seeds(text: str) -> range:
    """'A:B' (B exclusive) or a single seed 'A'."""
    try:
        if ":" in text:
            a, b = (int(x) for x in text.split(":", 1))
        else:
            a = int(text)
            b = a + 1
    except ValueError:
        raise ValueError(f"seeds must look like A:B (B exclusive) or A, got {text!r}") from None
    if b <= a or a < 0:
        raise ValueError(f"seeds {text!r}: need 0 <= A < B")
    return range(a, b)


def write_shard(out: Path, name: str, records: list[dict], keys: Sequence[str],
                line: Callable[[int, dict], dict]) -> int:
    """Writes ``shards/NAME.npz`` (the arrays ``keys`` of ``records``) and ``NAME.jsonl``.

    Both go to temporary names first; the ``.npz`` is renamed last, so its
    presence marks the chunk complete.
    """
    shards = out / "shards"
    shards.mkdir(parents=True, exist_ok=True)
    arrays = {}
    for key in keys:
        vals = [r[key] for r in records]
        if key == "scenario":
            arrays[key] = np.array(vals, dtype="U32")
        else:
            arrays[key] = np.stack([np.asarray(v) for v in vals]) if vals else np.zeros((0,))
    tmp = shards / f".{name}.tmp.npz"
    np.savez_compressed(tmp, **arrays)
    tmp_j = shards / f".{name}.tmp.jsonl"
    tmp_j.write_text("".join(json.dumps({"shard": name, "index": i, **line(i, r)}) + "\n"
                             for i, r in enumerate(records)))
    os.replace(tmp_j, shards / f"{name}.jsonl")
    os.replace(tmp, shards / f"{name}.npz")
    return len(records)

def _worker_init() -> None:
    import torch  # local: torch's start-up only where data is rendered

    torch.set_num_threads(1)


def _do_chunk(args) -> tuple[str, int, int]:
    """Renders and writes one chunk. The chunk owns its renderer, sized for its scenario,
    and closes it: a renderer is rebound (its textures uploaded again) for every scene
    anyway, and making one costs milliseconds next to the seconds of a scene build."""
    chunk, out, render, write, options = args
    records = []
    with Renderer.for_scenario(load_scenario(chunk.scenario)) as renderer:
        for seed in chunk.seeds:
            records += render(chunk.scenario, seed, renderer, **options)
    return chunk.name, write(Path(out), chunk, records), len(chunk.seeds)


def generate_shards(kind: str, scenarios: Sequence[str], seeds: Sequence[int],
                    out_dir: str | Path, *, render: Callable[..., list[dict]],
                    write: Callable[[Path, Chunk, list[dict]], int], options: dict,
                    settings: dict, workers: int = 1, progress: bool = True,
                    command: str = "", unit: str = "records",
                    prepare: Callable[[Path, list[Chunk]], dict] | None = None) -> dict:
    """Renders (or resumes) a sharded dataset: ``render(scenario, seed, renderer, **options)``
    gives one scene's records, ``write`` stores one chunk's.

    ``settings`` go to ``dataset.json`` and must agree when resuming or adding
    seeds (:class:`DatasetOptionsError` otherwise). ``prepare(out, chunks)``, when
    given, runs once the folder is accepted and before any rendering, with every chunk
    of the request; what it returns joins ``options``. Returns ``dataset.json``'s
    content plus ``n_records``, the records in the manifest.
    """
    out = Path(out_dir)
    for name in scenarios:
        load_scenario(name)  # fail early on a bad name, with the scenario error
    seeds = list(seeds)
    meta = {"format_version": FORMAT_VERSION, "kind": kind, "scenarios": list(scenarios),
            "seed_ranges": as_ranges(seeds), **settings, "commands": [command]}
    meta_path = out / "dataset.json"
    if meta_path.exists():
        # Resuming, or adding seeds: everything but the seeds must agree.
        old = json.loads(meta_path.read_text())
        keys = ("kind", "scenarios", *settings)
        defaults = {"kind": kind, "cameras": "all", "store_scale": 0.0}
        same = {k: old.get(k, defaults.get(k)) for k in keys}
        asked = {k: meta[k] for k in keys}
        if same != asked:
            differing = [k for k in keys if same[k] != asked[k]]
            raise DatasetOptionsError(
                f"{out} holds a dataset made with other options ({same}); resume or extend "
                f"it with the same {', '.join(differing)}", path=out, found=same, asked=asked)
        old_seeds = [s for a, b in old.get("seed_ranges", []) for s in range(a, b)]
        meta["seed_ranges"] = as_ranges(sorted(set(old_seeds) | set(seeds)))
        meta["commands"] = list(dict.fromkeys([*old.get("commands", []), command]))
    out.mkdir(parents=True, exist_ok=True)
    meta_path.write_text(json.dumps(meta, indent=1))
    all_chunks = plan_chunks(scenarios, seeds)
    if prepare is not None:
        options = {**options, **prepare(out, all_chunks)}
    chunks = [c for c in all_chunks if not (out / "shards" / f"{c.name}.npz").exists()]
    total_scenes = sum(len(c.seeds) for c in all_chunks)
    done_scenes = total_scenes - sum(len(c.seeds) for c in chunks)
    bar = tqdm(total=total_scenes, initial=done_scenes, unit="scene", disable=not progress,
               desc=f"rendering {kind}")
    n_new = 0

    def finished(_k: int, result: tuple[str, int, int]) -> None:  # a chunk's shard is written
        nonlocal n_new
        n, scenes = result[1:]
        n_new += n
        bar.update(scenes)
        bar.set_postfix({unit: n_new})

    jobs = [(c, str(out), render, write, options) for c in chunks]
    try:
        if workers <= 1:
            _worker_init()
            for k, job in enumerate(jobs):
                finished(k, _do_chunk(job))
        else:
            run_in_workers(_do_chunk, jobs, finished, workers=workers,
                           initializer=_worker_init)
    except WorkerDiedError:
        raise _died(out, all_chunks) from None
    finally:
        bar.close()
    return {**meta, "n_records": write_manifest(out)}


def _died(out: Path, chunks: list[Chunk]) -> DatasetIncompleteError:
    """The error of a generation whose worker died, naming the chunks of the request that
    have no shard yet (not those whose shard was written while the result was on its way)."""
    left = [c.name for c in chunks if not (out / "shards" / f"{c.name}.npz").exists()]
    shown = ", ".join(left[:5]) + (f" and {len(left) - 5} more" if len(left) > 5 else "")
    return DatasetIncompleteError(
        f"a worker process died (killed, out of memory or crashed inside MuJoCo); "
        f"{len(left)} of {len(chunks)} chunks did not finish ({shown}). The finished "
        f"shards are kept in {out / 'shards'}; generating the same dataset there again "
        "renders only the rest", path=out, unfinished=left)


def as_ranges(seeds: Iterable[int]) -> list[list[int]]:
    """Sorted seeds as [start, stop) ranges."""
    out: list[list[int]] = []
    for s in sorted(set(seeds)):
        if out and out[-1][1] == s:
            out[-1][1] = s + 1
        else:
            out.append([s, s + 1])
    return out


def seed_ranges(data_dir: str | Path) -> list[list[int]]:
    """The scene seeds of a dataset folder as [start, stop) ranges ([] when unknown)."""
    meta = Path(data_dir) / "dataset.json"
    return json.loads(meta.read_text()).get("seed_ranges", []) if meta.exists() else []


def training_seeds(data_dirs: str | Path | Sequence[str | Path]) -> list[list[int]]:
    """The seeds of one or several dataset folders, merged into [start, stop) ranges: what a
    checkpoint records as ``train_seeds``, so evaluations can warn about an overlap."""
    dirs = [data_dirs] if isinstance(data_dirs, str | Path) else list(data_dirs)
    return as_ranges(s for d in dirs for a, b in seed_ranges(d) for s in range(a, b))


def write_manifest(out: Path) -> int:
    lines = []
    for p in sorted((out / "shards").glob("*.jsonl")):
        # A worker killed while writing leaves hidden temporaries, never a shard's name.
        if not p.name.startswith(".") and (out / "shards" / f"{p.stem}.npz").exists():
            lines.append(p.read_text())
    (out / "manifest.jsonl").write_text("".join(lines))
    return sum(t.count("\n") for t in lines)


def load_shards(data_dir: str | Path, kind: str, keys: Sequence[str],
                first: str) -> dict[str, np.ndarray]:
    """The concatenated arrays ``keys`` of a ``kind`` dataset's complete shards.

    A shard that cannot be read is skipped with a warning naming it; a folder
    that is not such a dataset, or has nothing readable, stops with a
    :class:`DatasetError`. ``first`` is the array whose length counts records.
    """
    d = Path(data_dir)
    meta = d / "dataset.json"
    if not meta.exists():
        raise NoDatasetError(f"{d} is not a {kind} dataset (no dataset.json)", path=d,
                             kind=kind)
    try:
        found = json.loads(meta.read_text()).get("kind", "keypoints")
    except (json.JSONDecodeError, AttributeError) as exc:
        raise DatasetError(f"{meta} is not readable JSON ({exc}); re-create the folder") from None
    if found != kind:
        raise DatasetError(f"{d} holds a {found} dataset, not a {kind} one")
    paths = [p for p in sorted((d / "shards").glob("*.npz")) if not p.name.startswith(".")]
    if not paths:
        raise DatasetError(f"{d} has no shards yet; run `fetchbench dataset {kind}` into it")
    parts: dict[str, list] = {k: [] for k in keys}
    for p in paths:
        try:
            with np.load(p) as z:
                if len(z[first]) == 0:
                    continue
                arrs = {k: z[k] for k in keys}
        except Exception as exc:  # zipfile / numpy errors: report, never use
            warnings.warn(f"skipping corrupt shard {p}: {exc}", stacklevel=3)
            continue
        for k in keys:
            parts[k].append(arrs[k])
    if not parts[first]:
        raise DatasetError(f"{d}: no readable records")
    return {k: np.concatenate(v) for k, v in parts.items()}


def split_by_scene(records, val_fraction: float = 0.1,
                   seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Train / validation indices with whole scenes on one side (no leakage between views).

    ``records``: a loaded data set (crops or frames) with ``scenario`` and ``seed`` arrays.
    """
    if val_fraction <= 0:
        return np.arange(len(records)), np.zeros(0, int)
    keys = np.char.add(records.arrays["scenario"], records.arrays["seed"].astype(str))
    uniq = np.unique(keys)
    rng = np.random.default_rng(seed)
    val_keys = set(rng.choice(uniq, size=max(1, int(round(len(uniq) * val_fraction))),
                              replace=False).tolist())
    is_val = np.array([k in val_keys for k in keys])
    return np.flatnonzero(~is_val), np.flatnonzero(is_val)
