"""Calibrates the two-stage estimator's covariances on development seeds.

Runs learned episodes with the raw first-order covariances (``uncertainty_calibrated``
off) on development seeds, compares every logged estimate of the target (NavCam ones and
each wrist look's) with the truth, and finds per source kind the factors on the standard
deviations that make the errors fit their covariances at the 90th percentile: one factor
for each principal direction of the centre's covariance (most certain first; a raw
covariance gets the shape wrong, not only the size), fitted so that the error along that
direction over its sigma has |N(0, 1)|'s 90th percentile, and one for the axis, fitted to
the Rayleigh one. Not at the median: the errors' tails are
heavier than a Gaussian's, and the loop's agreement test must accept nine in ten
estimates of a tube, not half (calibrated at the median, 27 % of the NavCam stereo
estimates fell outside the test on development seeds; at the 90th percentile, 7 %).
Writes ``perception/weights/uncertainty.json`` for the keypoint weights it was measured
with (their SHA-256), with the command, the seeds and per source the share of estimates
beyond the loop's agreement test.

    python scripts/calibrate_uncertainty.py --seed 100000 --episodes 20 --workers 2 \
        --out-run out/calibration-run

Other keypoint weights W (``--keypoint-weights W``) get their calibration beside them,
``W.uncertainty.json``, where the estimator finds it (``Calibration.for_weights``).

Re-run it whenever the keypoint or detector weights change (the regeneration scripts
do). Only development seeds are allowed.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
from pathlib import Path

import numpy as np
from scipy.stats import norm

import sim
from fetch_tasks.episode import EstimatorConfig
from fetch_tasks.records import Outcome
from fetch_tasks.runner import EpisodeSpec, match_finished, read_results, run_episodes  # noqa: E501
from perception.defaults import KEYPOINT_WEIGHTS
from perception.uncertainty import (
    AXIS_AGREE_SIGMAS,
    AXIS_FLOOR_RAD,
    CHI2_3_AGREE,
    MODEL_FLOOR_M,
    axis_angle_rad,
    calibration_file,
    source_kind,
    weights_sha256,
)
from sim.seeds import SEED_RANGES

QUANTILE = 0.9
NORMAL_Q90 = float(norm.ppf(0.5 + QUANTILE / 2))
"""|N(0, 1)|'s quantile: a direction's error over its sigma."""
RAYLEIGH_Q90 = float(np.sqrt(-2 * np.log(1 - QUANTILE)))
SCENARIOS = ("nominal", "low_sun", "dusty", "occluded", "multi_tube", "high_mast", "mars_yard")
NEAR_TRUTH_M = 0.10  # estimates of another tube (multi_tube) are left out


def samples(records: list[Outcome]
            ) -> dict[str, list[tuple[np.ndarray, np.ndarray, float, float]]]:
    """Per source kind: (centre error (3,) m, raw centre covariance (3, 3) m², axis angle
    rad, raw axis sigma rad) of every logged estimate near the target's truth (read from
    its JSON: the covariance as logged, not as :class:`TubeEstimate` re-derives it)."""
    out: dict[str, list] = {}
    for r in records:
        p = r.perception
        if p is None or r.true_centre is None:
            continue
        c_true, a_true = np.array(r.true_centre), np.array(r.true_axis)
        ests = list(p.navcam.estimates) if p.navcam is not None else []
        ests += [w.estimate for w in p.wrist if w.estimate]
        for e in ests:
            if "cov_centre_mm2" not in e:
                continue
            d = np.array(e["centre_world"]) - c_true
            if np.linalg.norm(d) > NEAR_TRUTH_M:
                continue
            cov_c = np.array(e["cov_centre_mm2"]) * 1e-6
            # A stereo estimate whose views gave too few residuals has no axis covariance:
            # its centre still counts, its axis does not.
            sigma_a = (float(np.sqrt(max(np.linalg.eigvalsh(np.array(e["cov_axis_rad2"]))[-1],
                                         0.0))) if "cov_axis_rad2" in e else None)
            out.setdefault(source_kind(e["source"]), []).append(
                (d, cov_c, axis_angle_rad(np.array(e["axis_world"]), a_true), sigma_a))
    return out


def _components(s) -> tuple[np.ndarray, np.ndarray]:
    """Per sample, the centre error along its covariance's principal directions (most
    certain first) and the sigmas there: (N, 3) errors (m), (N, 3) sigmas (m)."""
    errs, sig = [], []
    for d, cov, _, _ in s:
        lam, V = np.linalg.eigh(cov)
        errs.append(np.abs(V.T @ d))
        sig.append(np.sqrt(np.maximum(lam, 0.0)))
    return np.array(errs), np.array(sig)


def _axis_ratio(s, f: float) -> np.ndarray:
    """Axis error over its calibrated sigma, for the samples that have an axis sigma."""
    return np.array([a / np.sqrt(f**2 * sa**2 + AXIS_FLOOR_RAD**2) for _, _, a, sa in s
                     if sa is not None])


def _centre_m2(s, fc: tuple[float, float, float]) -> np.ndarray:
    errs, sig = _components(s)
    return np.sum(errs**2 / ((np.asarray(fc) * sig) ** 2 + MODEL_FLOOR_M**2), axis=1)


def _solve(stat, target: float) -> float:
    """The factor f in [1e-2, 1e3] where the statistic's :data:`QUANTILE` (falling in f)
    is ``target``."""
    lo, hi = np.log(1e-2), np.log(1e3)
    for _ in range(60):
        mid = (lo + hi) / 2
        if float(np.quantile(stat(np.exp(mid)), QUANTILE)) > target:
            lo = mid
        else:
            hi = mid
    return float(np.exp((lo + hi) / 2))


def _axis_outside(s, f: float) -> np.ndarray:
    """Per sample: its axis fails the agreement test (never, without an axis sigma)."""
    return np.array([sa is not None and a / np.sqrt(f**2 * sa**2 + AXIS_FLOOR_RAD**2)
                     > AXIS_AGREE_SIGMAS for _, _, a, sa in s])


def calibrate(records: list[Outcome]) -> dict[str, dict]:
    """Per source kind: three centre factors (one per principal direction of the raw
    covariance, most certain first) and an axis factor, with what they were fitted on."""
    factors = {}
    for kind, s in sorted(samples(records).items()):
        if len(s) < 8:
            print(f"{kind}: only {len(s)} estimates, left uncalibrated", file=sys.stderr)
            continue
        errs, sig = _components(s)
        fc = tuple(_solve(lambda f, e=errs[:, k], g=sig[:, k]: e / np.sqrt((f * g) ** 2
                                                                             + MODEL_FLOOR_M**2),
                          NORMAL_Q90) for k in range(3))
        fa = _solve(lambda f, s=s: _axis_ratio(s, f), RAYLEIGH_Q90)
        err_mm = np.array([np.linalg.norm(d) for d, *_ in s]) * 1000
        factors[kind] = {
            "centre": [round(f, 4) for f in fc], "axis": round(fa, 4), "n": len(s),
            "error_mm_median": round(float(np.median(err_mm)), 2),
            "error_mm_p90": round(float(np.percentile(err_mm, 90)), 2),
            "outside_agreement_share": round(float(np.mean(
                (_centre_m2(s, fc) > CHI2_3_AGREE) | _axis_outside(s, fa))),
                3),
        }
        print(f"{kind:16s} n {len(s):4d}  factors centre "
              f"{' '.join(f'{f:.3f}' for f in fc)} axis {fa:7.3f}  "
              f"error {factors[kind]['error_mm_median']:.1f} / p90 "
              f"{factors[kind]['error_mm_p90']:.1f} mm  outside the agreement test "
              f"{100 * factors[kind]['outside_agreement_share']:.0f} %")
    return factors


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=SEED_RANGES["dev"].start)
    ap.add_argument("--episodes", type=int, default=20, help="per scenario (default 20)")
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--out-run", type=Path, default=Path("out/calibration-run"))
    ap.add_argument("--keypoint-weights", type=Path, default=KEYPOINT_WEIGHTS)
    ap.add_argument("--detector-weights", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=None,
                    help="default: the shipped perception/weights/uncertainty.json for the "
                         "shipped weights, W.uncertainty.json beside other weights W (where "
                         "the estimator looks for it)")
    a = ap.parse_args(argv)
    a.out = a.out or calibration_file(a.keypoint_weights)
    dev = SEED_RANGES["dev"]
    if not (a.seed in dev and a.seed + a.episodes - 1 in dev):
        raise SystemExit(f"calibrate on development seeds only ({dev.describe()})")
    config = EstimatorConfig("learned", keypoint_weights=str(a.keypoint_weights),
                             detector_weights=str(a.detector_weights or ""),
                             uncertainty_calibrated=False)
    specs = [EpisodeSpec(sim.load_scenario(n), a.seed + i, config)
             for n in a.scenarios.split(",") for i in range(a.episodes)]
    done, _ = read_results(a.out_run / "results.jsonl")  # resumes a killed calibration run
    finished = match_finished(specs, done)
    records = run_episodes(specs, a.out_run, workers=a.workers, finished=finished)
    factors = calibrate(records)
    a.out.write_text(json.dumps({
        "keypoint_weights": a.keypoint_weights.name,
        "keypoint_weights_sha256": weights_sha256(a.keypoint_weights),
        "seeds": [a.seed, a.seed + a.episodes], "scenarios": a.scenarios.split(","),
        "command": "python scripts/calibrate_uncertainty.py " + " ".join(
            shlex.quote(x) for x in (argv if argv is not None else sys.argv[1:])),
        "factors": factors}, indent=1, allow_nan=False) + "\n")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
