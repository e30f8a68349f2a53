"""``fetchbench run`` plays ``TubeFetchEnv`` with an agent (the one loop), and its records
are those of the loop before it, seed for seed.

``tests/data/one_loop_records.jsonl`` holds records ``fetchbench run`` wrote before the
one loop (commit 13a4b86; test seeds 210,000+, and the held-out episodes
``test_env.py`` plays), trimmed by :func:`trim`: no ``timings``, and the bulky
``perception`` field as a digest. Each line is ``{"config": EstimatorConfig kwargs,
"record": trimmed record}``: the learned estimator on the perceived and the exact ground,
the oracle with and without errors, and plug-ins that take the loop down its rarer paths
(:mod:`stub_estimators`). They were made with, e.g.::

    fetchbench run --suite default --episodes 2 --seed 210000 [--estimator oracle]
        [--ground exact] --out DIR
    python tests/fetch_tasks/test_one_loop_records.py DIR... > tests/data/one_loop_records.jsonl

New shipped weights change the learned and plug-in records (not the oracle's); they are
played again, on the same seeds and configurations, with::

    python tests/fetch_tasks/test_one_loop_records.py --replay oracle > new.jsonl

A change of the loop or of the perceived map is played again the same way with a label
no record starts with (``--replay none``), so that the oracle's records are checked too.
On 2026-12-23 (the map's rover blind spot, the wider wrist search, centre-only
agreement of two looks) that changed 5 of the 109: learned occluded 210001 on both
grounds (grasped 31.7 -> 2.0 and 6.0 mm), learned dusty 210002 (41.2 -> 36.9 mm) and
learned occluded 1003 on both grounds (still failed); the oracle's were unchanged. Later
that day (the wrist map's bound over cells neither view matched, and a grasp far from
every mapped look pose mapping the ground there first) 1 changed: learned occluded 1003
on the perceived ground, still missed at an estimate 282 mm off, after a second ground
look there (3.75 s of simulated time more; the map's ground under the fingers 95 mm off
the true one instead of 173). On 2026-12-24 (the wrist pair's depth for the estimator,
``TubeFetch-v2``, and a ground look at every look) 45 changed, all the learned and
plug-in records on the perceived ground: learned occluded 1001 won (a collision before,
lifted now after two looks), none was lost; the grasped estimate's error fell in 33 and
grew in 12 (median change -0.37 mm; high_mast 210000 3.2 -> 0.5 mm, dusty 210002 36.9 ->
25.0 mm, occluded 1003 282 -> 404 mm, still missed). In 13 a second look took about
3.7 s more of simulated time (its ground look). The oracle's and the exact ground's were
unchanged.
Later on 2026-12-24 (the wrist tilt from the pair's pieces) 44 changed, the learned and
plug-in records on the perceived ground: none won or lost; the grasped axis error fell in
33 and grew in 11 (median 1.07 -> 0.49 deg); the position moved in two, which now took
one look instead of two (multi_tube 210005 0.6 -> 2.1 mm, high_mast 210006 1.2 -> 1.4
mm). The oracle's and the exact ground's were unchanged.
On 2026-12-24, third session (the mask's ends along the axis, the pair's ground and
hidden end) 65 changed, all learned or plug-in records, 17 of them on the exact ground
(where the mask's ends apply without the pair): none won or lost; the grasped position
fell in 40 and grew in 25 (median change -0.14 mm; p90 27.9 -> 4.2 mm; dusty 210001-
210006 on the perceived ground 23-40 -> 0.8-2.3 mm, occluded 6008 32.6 -> 4.8 mm). Six
took a second look they had not taken. The oracle's were unchanged.
On 2026-12-24, fourth session (the NavCam map's islands, the move to the pre-grasp
refused only where no route gets there, a grasp that steps along the axis) 2 changed:
learned occluded 210006 on the perceived ground won (its route to the look pose had
been refused before any look; lifted now, grasped 2.2 mm off after two looks), and
learned occluded 1000 on the perceived ground kept its failure (a NavCam estimate 139
mm off, the pad on a rock) with the map's ground under its fingers 3.5 -> -2.1 mm off.
The oracle's and the exact ground's were unchanged.
On 2026-12-24, seventh session (new keypoint weights: heatmap + axis trained to a
budget, and their calibration) 71 changed, every learned and plug-in record that uses
them, 18 of them on the exact ground; the oracle's were unchanged. None won and two
were lost, both occluded: 210002 on the perceived ground (a NavCam estimate 25 mm /
18.7 deg off, against 46.9 mm / 11.1 deg before; no route to the look pose was found,
so no look was taken), and 1005 on the exact ground (the wrist look's estimate, 10.3 mm
/ 12.3 deg off, was outvoted by the NavCam one, 40.6 mm / 43 deg off, and the grasp
missed). The grasped position fell in 38 and grew in 33 (median change -0.13 mm).
Occluded 6008 was lifted at the NavCam estimate, 35.9 mm off (4.8 mm before).
On 2026-12-24, eighth session (the looks-nearer rule: two looks much nearer each other
than either is to the NavCam estimate outvote it) 3 changed, all learned, none won or
lost: dusty 210003 was grasped at the two looks fused, 10.6 mm off, instead of the better
look alone, 1.9 mm off (lifted both times); occluded 6008 at the fused looks, 3.65 mm off,
instead of the NavCam estimate, 35.9 mm off (lifted); and occluded 1005 on the exact
ground at the fused looks, 15.6 mm / 13.8 deg off, instead of the NavCam estimate,
40.6 mm / 43 deg off, still lost (it slipped, where it missed before).
On 2026-12-25 (new detector weights, docs/detector/candidate.md) 71 changed, every
learned and plug-in record, 18 of them on the exact ground; the oracle's were unchanged.
Two were won: occluded 1003 on the perceived ground (a wrist look now found the tube:
grasped 0.6 mm off, 454 mm before) and occluded 1005 on the exact ground (0.6 mm, 15.6
before). Two were lost: low_sun 210001 on the exact ground (the look's estimate 19.1 mm /
21.4 deg off against 2.6 mm before, grasped at 20 mm: missed; its NavCam estimate was
0.7 mm off) and occluded 6008 on the perceived ground (grasped at the NavCam estimate,
43 mm off: missed). Occluded 1003 on the exact ground kept its failure (a descent onto a
rock, missed before). The grasped position fell in 38 and grew in 33 (median change
-0.05 mm).

On 2026-12-25, thirteenth session (``one_end_stereo``: the NavCam estimate of a tube with
one end hidden, from the masks' axis line and the seen end's keypoints) 10 changed, all
learned, 2 of them on the exact ground; the oracle's and the plug-ins' were unchanged. Two
were won, both occluded on the perceived ground: 210002 (its route to the look pose had
been refused; now two looks, grasped 1.4 mm off) and 6008 (grasped at a NavCam estimate
43 mm off and missed; now 4.4 mm off, lifted at 4.1). None was lost. The NavCam estimate
the arm went for fell in 8 (dusty 210006 55.9 -> 3.0 mm, dusty 210001 27.4 -> 2.5 mm on
both grounds, occluded 210001 31.7 -> 12.2 mm on both) and grew in 2 (occluded 210002
30.2 -> 47.1 mm, where a look then found the tube; occluded 210006 19.3 -> 19.6 mm).
On 2026-12-25, fifteenth session (``lying_stereo``: a NavCam estimate standing steeper
than a lying tube laid on the masks' line, docs/closed_loop/lying_stereo.md) 5 changed,
all learned, 1 on the exact ground; none won or lost. The NavCam estimate the arm went
for fell in 4: dusty 210003 52.3 -> 14.2 mm (its grasped estimate grew 21.4 -> 31.1 mm,
still lifted), occluded 210002 47.1 -> 3.8 mm, occluded 1001 39.5 -> 2.4 mm on both
grounds (grasped 2.5 -> 2.8 and 5.2 -> 3.0 mm); in high_mast 210006 only an estimate
the arm did not go for changed (the perception digest).
The default run replays a few (3 learned, 6 oracle); ``-m slow`` replays all.

**The platform.** The learned and plug-in records hold to the last digit only on the
numerical platform that stored them: the CPU's kernels in OpenBLAS, PyTorch and
llvmpipe, and the number of cores (PyTorch's thread count). On 2026-12-24 a machine
with another CPU (AMD EPYC with AVX-512, where the records had been made on another)
played 2 of the 3 fast learned records with another perception digest, and the wrist
estimates of occluded 1004-1005 up to 0.8 mm and 2.3 deg apart; ``OPENBLAS_CORETYPE``
alone changes them. :func:`numerics_fingerprint` digests those libraries' results on
fixed inputs (none of fetchbench's code); ``tests/data/one_loop_platform.txt`` holds the
one of the machine that stored the records. Where the two agree a record must match
every field (:func:`mismatches`); elsewhere it must match what a platform cannot change
(the scene, the target, success and failure) and the grasped estimate's errors within
:data:`PORTABLE_MM` / :data:`PORTABLE_DEG` (or 10 %). The oracle's records use no
network and hold everywhere. That machine then played the records again (``--replay
oracle``, the code unchanged): 36 of the 109 changed, none of the oracle's; no success or
failure changed, and the grasped estimate's errors moved by at most 0.71 mm and 0.93 deg
(the 21 that moved: median 0.007 mm). All 109 made before pass the portable comparison
against them. The stored records and the fingerprint are now that machine's; a new
fingerprint is written with ``python tests/fetch_tasks/test_one_loop_records.py
--fingerprint > tests/data/one_loop_platform.txt`` whenever the records are played again.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data" / "one_loop_records.jsonl"
PLATFORM = ROOT / "tests" / "data" / "one_loop_platform.txt"
PORTABLE_MM = 3.0
PORTABLE_DEG = 3.0
# what no numerical platform may change: the scene, the estimator, the outcome
PORTABLE_EXACT = ("scenario", "seed", "estimator", "ground", "n_tubes", "target",
                  "true_centre", "true_axis", "success", "failure")
# (estimator label, scenario, seed): a re-look ending at the NavCam estimate on the
# exact ground (the plan re-made from the look pose), two looks and a mask pose, an
# estimate out of reach skipped first; the oracle with and without errors, one tube
# and several.
FAST = {("learned[exact ground]", "occluded", 210001), ("learned", "dusty", 210000),
        ("tests.fetch_tasks.stub_estimators:far_first", "multi_tube", 210000),
        ("oracle", "nominal", 210000), ("oracle", "multi_tube", 210000),
        ("oracle", "multi_tube", 210001), ("oracle", "occluded", 210000),
        ("oracle+12mm/15deg(random)", "dusty", 210000),
        ("oracle+12mm/15deg(random)", "multi_tube", 210002)}


def trim(record: dict) -> dict:
    """A record without its timings, its ``perception`` field as a sha256 digest."""
    out = {k: v for k, v in record.items() if k not in ("timings", "perception")}
    if record.get("perception") is not None:
        text = json.dumps(record["perception"], sort_keys=True)
        out["perception_sha256"] = hashlib.sha256(text.encode()).hexdigest()[:16]
    return out


@functools.cache
def numerics_fingerprint() -> str:
    """A digest of what the numerical libraries give on fixed inputs, on this machine:
    numpy's linear algebra (OpenBLAS), a small convolutional network in PyTorch at the
    thread count every learned episode uses, OpenCV's PnP and block matching, and a
    bare MuJoCo render with a shadow map and MSAA (the renderer must be able to start).
    None of fetchbench's code goes in, so a change of the code leaves it as it is."""
    import cv2
    import mujoco
    import numpy as np
    import torch

    from fetch_tasks.resources import networks_on_every_cpu

    rng = np.random.default_rng(0)
    parts = [str(os.cpu_count()).encode()]
    a, m = rng.normal(size=(64, 6)), rng.normal(size=(200, 200))
    parts += [np.linalg.lstsq(a, a[:, 0] + 0.1, rcond=None)[0].tobytes(),
              np.linalg.svd(a[:3, :3])[0].tobytes(), (m @ m).tobytes(),
              np.linalg.eigh(m @ m.T)[1][:, :3].tobytes()]
    networks_on_every_cpu()  # the thread count every learned episode sets
    gen = torch.Generator().manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Conv2d(3, 16, 3, padding=1), torch.nn.ReLU(),
                              torch.nn.Conv2d(16, 8, 3, stride=2), torch.nn.Flatten(),
                              torch.nn.LazyLinear(4))
    with torch.no_grad():
        x = torch.rand(2, 3, 64, 64, generator=gen)
        net(x)  # sizes the lazy layer
        for p in net.parameters():
            p.copy_(torch.rand(p.shape, generator=gen) - 0.5)
        parts.append(net(x).numpy().tobytes())
    pts = rng.uniform(-0.1, 0.1, size=(12, 3)) + [0, 0, 1]
    k = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])
    uv = (pts @ k.T)[:, :2] / pts[:, 2:] + rng.normal(scale=0.5, size=(12, 2))
    _, rvec, tvec, _ = cv2.solvePnPRansac(pts, uv, k, None, flags=cv2.SOLVEPNP_ITERATIVE)
    left = (rng.uniform(size=(96, 128)) * 255).astype(np.uint8)
    disp = cv2.StereoSGBM_create(numDisparities=16, blockSize=5).compute(
        left, np.roll(left, -4, axis=1))
    parts += [rvec.tobytes(), tvec.tobytes(), disp.tobytes()]
    model = mujoco.MjModel.from_xml_string(
        '<mujoco><visual><quality shadowsize="1024" offsamples="4"/></visual>'
        '<worldbody><light pos="0.3 0 2" dir="-0.1 0 -1" castshadow="true"/>'
        '<geom type="plane" size="1 1 0.1" rgba="0.7 0.4 0.3 1"/>'
        '<geom type="capsule" size="0.03 0.1" pos="0 0 0.1" euler="0 80 20" rgba="0.8 0.8 0.9 1"/>'
        '<camera name="c" pos="0.6 -0.6 0.6" xyaxes="1 1 0 -0.4 0.4 1"/></worldbody></mujoco>')
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    with mujoco.Renderer(model, 96, 128) as renderer:
        renderer.update_scene(data, camera="c")
        parts.append(renderer.render().tobytes())
    return hashlib.sha256(b"".join(parts)).hexdigest()[:16]


def on_the_storing_platform() -> bool:
    """Whether this machine's :func:`numerics_fingerprint` is the stored records' own."""
    return numerics_fingerprint() == PLATFORM.read_text().strip()


def mismatches(played: dict, stored: dict) -> dict:
    """The fields of the trimmed record ``played`` that do not match ``stored``, as
    ``{field: (played, stored)}``: every field to the last digit on the platform that
    stored the records, elsewhere :data:`PORTABLE_EXACT` and the grasped estimate's
    errors within :data:`PORTABLE_MM` and :data:`PORTABLE_DEG` or 10 % (see the module
    docstring). A field ``played`` lacks is not compared (the env's info has fewer)."""
    if on_the_storing_platform():
        return {k: (played[k], v) for k, v in stored.items()
                if k in played and played[k] != v} | \
            {k: (v, None) for k, v in played.items() if k not in stored}
    out = {k: (played[k], stored[k]) for k in PORTABLE_EXACT
           if k in played and played[k] != stored[k]}
    for key, tolerance in (("position_error_mm", PORTABLE_MM),
                           ("axis_error_deg", PORTABLE_DEG)):
        b = stored[key]
        a = played.get(key, b)
        if (a is None) != (b is None) or (
                a is not None and abs(a - b) > max(tolerance, 0.1 * abs(b))):
            out[key] = (a, b)
    return out


def _stored() -> list[tuple[dict, dict]]:
    return [(e["config"], e["record"]) for e in map(json.loads, DATA.read_text().splitlines())]


def stored_record(config: dict, scenario: str, seed: int) -> dict:
    """The stored (trimmed) record of ``EstimatorConfig(**config)`` on ``scenario``, ``seed``."""
    (record,) = [r for c, r in _stored() if c == config and r["scenario"] == scenario
                 and r["seed"] == seed]
    return record


def _id(entry: tuple[dict, dict]) -> str:
    r = entry[1]
    return f"{r['estimator']}-{r['scenario']}-{r['seed']}"


def _cases():
    for entry in _stored():
        r = entry[1]
        fast = (r["estimator"], r["scenario"], r["seed"]) in FAST
        # the oracle looks at nothing, unless it maps the perceived ground
        renders = not r["estimator"].startswith("oracle") or entry[0].get("ground") == "perceived"
        marks = ([] if fast else [pytest.mark.slow]) + ([pytest.mark.renderer] if renders else [])
        yield pytest.param(entry, id=_id(entry), marks=marks)


@pytest.fixture(scope="module")
def shared_resources():
    from fetch_tasks.resources import EpisodeResources

    with EpisodeResources() as resources:
        yield resources


def test_the_fast_set_is_stored():
    stored = {(r["estimator"], r["scenario"], r["seed"]) for _, r in _stored()}
    assert FAST <= stored


@pytest.mark.parametrize("storing_platform", [True, False])
def test_off_the_storing_platform_a_record_still_keeps_its_outcome(storing_platform,
                                                                   monkeypatch):
    monkeypatch.setattr(sys.modules[__name__], "on_the_storing_platform",
                        lambda: storing_platform)
    stored = stored_record({"kind": "learned"}, "nominal", 210000)
    digits = {**stored, "perception_sha256": "0" * 16,
              "position_error_mm": stored["position_error_mm"] + PORTABLE_MM - 0.1}
    assert (mismatches(digits, stored) != {}) is storing_platform
    far = {**stored, "axis_error_deg": stored["axis_error_deg"] + PORTABLE_DEG + 0.1}
    assert set(mismatches(far, stored)) >= {"axis_error_deg"}
    lost = {**stored, "success": False, "failure": "slipped"}
    assert set(mismatches(lost, stored)) >= {"success", "failure"}
    assert mismatches(stored, stored) == {}


@pytest.mark.parametrize("entry", list(_cases()))
def test_a_stored_record_is_played_again_unchanged(entry, shared_resources, monkeypatch):
    import sim
    from fetch_tasks.episode import EstimatorConfig, run_episode

    config, stored = entry
    monkeypatch.syspath_prepend(str(ROOT))  # the stub plug-ins: tests.fetch_tasks.stub_...
    outcome = run_episode(sim.load_scenario(stored["scenario"]), stored["seed"],
                          EstimatorConfig(**config), resources=shared_resources)
    record = trim(outcome.to_json())
    assert record.keys() == stored.keys()
    assert mismatches(record, stored) == {}


def _replay(keep: str) -> None:
    """Prints the stored lines with every record whose estimator label does not start
    with ``keep`` played again (for new shipped weights: ``--replay oracle`` keeps the
    oracle's records, which use no weights, and re-plays the learned and plug-in ones)."""
    import sim
    from fetch_tasks.episode import EstimatorConfig, run_episode
    from fetch_tasks.resources import EpisodeResources
    from fetch_tasks.runner import finite_or_null

    sys.path.insert(0, str(ROOT))  # the stub plug-ins
    with EpisodeResources() as resources:
        for config, stored in _stored():
            if not stored["estimator"].startswith(keep):
                outcome = run_episode(sim.load_scenario(stored["scenario"]), stored["seed"],
                                      EstimatorConfig(**config), resources=resources)
                stored = trim(finite_or_null(outcome.to_json()))  # as results.jsonl has it
            print(json.dumps({"config": config, "record": stored}), flush=True)


def _main(run_dirs: list[str]) -> None:
    """Prints the stored lines of the runs in ``run_dirs`` (their config.json and
    results.jsonl)."""
    from fetch_tasks.episode import EstimatorConfig

    default = EstimatorConfig("learned").__dict__
    for run in map(Path, run_dirs):
        cfg = json.loads((run / "config.json").read_text())["estimator_config"]
        kwargs = {k: v for k, v in cfg.items() if k == "kind" or v != default.get(k)}
        ground = kwargs.pop("ground", None)
        if ground is not None and EstimatorConfig(**kwargs).ground != ground:
            kwargs["ground"] = ground  # not the estimator's default
        for line in (run / "results.jsonl").read_text().splitlines():
            print(json.dumps({"config": kwargs, "record": trim(json.loads(line))}))


if __name__ == "__main__":
    if sys.argv[1:2] == ["--fingerprint"]:  # > tests/data/one_loop_platform.txt
        print(numerics_fingerprint())
    elif sys.argv[1:2] == ["--replay"]:
        _replay(sys.argv[2])
    else:
        _main(sys.argv[1:])
