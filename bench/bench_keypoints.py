"""Stage-2 benchmark: U-Net latency, decoding, PnP / stereo time and training throughput.

    python bench/bench_keypoints.py [--weights CKPT] [--reps 30]

U-Net latency per crop at batch 1 and batch 16, with 1 and 2 torch threads;
decode time per crop for each representation (on the model's own output for
the checkpoint's representation, on exact encodings for the others); PnP and
stereo time; training throughput (crops/s, forward + backward + Adam step,
batch 32) for each representation. Reports medians; this machine is noisy.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import torch


def _median_s(fn, reps: int) -> float:
    fn()  # warm-up
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def compare_solvers(g, scheme: str, n: int = 300, noise_px: float = 1.0) -> dict:
    """Median pose errors of each RANSAC solver on noisy projections (wrist-like views)."""
    from scipy.spatial.transform import Rotation

    from perception.pose import PNP_SOLVERS, canonical_T_cam_tube, solve_pnp
    from sim.camera import intrinsics_from_fovy, project_cam
    from sim.transforms import axis_angle_deg, make_T, transform_points

    K = intrinsics_from_fovy(58, 640, 480)
    P = g.keypoints(scheme).p_tube
    rng = np.random.default_rng(1)
    cases = []
    while len(cases) < n:
        # Lying tubes seen from above, as the wrist sees them: axis within 30 deg of the image.
        R = Rotation.from_euler("zyx", [rng.uniform(0, 2 * np.pi), rng.uniform(-0.5, 0.5),
                                        np.pi / 2]).as_matrix()
        t = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), rng.uniform(0.25, 0.5)])
        T = canonical_T_cam_tube(make_T(R, t))
        uv = project_cam(K, transform_points(T, P)) + rng.normal(0, noise_px, (len(P), 2))
        cases.append((T, uv))
    out = {}
    for name in PNP_SOLVERS:
        pos, ax, fail = [], [], 0
        for T, uv in cases:
            est = solve_pnp(uv, K, P, solver=name)
            if est is None:
                fail += 1
                continue
            pos.append(np.linalg.norm(est.centre_cam - T[:3, 3]) * 1000)
            ax.append(axis_angle_deg(est.axis_cam, T[:3, 2]))
        out[name] = {"position_error_mm_median": round(float(np.median(pos)), 2),
                     "axis_error_deg_median": round(float(np.median(ax)), 2),
                     "failure_rate": round(fail / n, 3), "noise_px": noise_px}
    return out


def main() -> None:
    from perception.defaults import KEYPOINT_WEIGHTS
    from perception.keypoints.encodings import REPRESENTATIONS, decode, encode
    from perception.keypoints.model import KeypointModel
    from perception.keypoints.unet import KeypointUNet, UNetConfig
    from perception.pose import solve_pnp, solve_stereo
    from perception.training import n_parameters
    from sim.camera import CameraModel, intrinsics_from_fovy, project_cam
    from sim.transforms import make_T, transform_points
    from sim.tube import TubeGeometry

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--weights", type=Path, default=KEYPOINT_WEIGHTS)
    ap.add_argument("--reps", type=int, default=30)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()

    model = KeypointModel.load(args.weights)
    cfg = model.config
    rng = np.random.default_rng(0)
    res: dict = {"weights": str(args.weights), "config": cfg.to_json(),
                 "parameters": n_parameters(model.net),
                 "weights_file_mb": round(args.weights.stat().st_size / 1e6, 2)}
    x1 = torch.rand(1, 3, 128, 128)
    x16 = torch.rand(16, 3, 128, 128)
    lat = {}
    for threads in (1, 2):
        torch.set_num_threads(threads)
        with torch.inference_mode():
            b1 = _median_s(lambda: model.net(x1), args.reps)
            b16 = _median_s(lambda: model.net(x16), max(5, args.reps // 3))
        lat[f"{threads}_threads"] = {"batch1_ms_per_crop": round(b1 * 1e3, 2),
                                     "batch16_ms_per_crop": round(b16 / 16 * 1e3, 2)}
    res["unet_latency"] = lat
    torch.set_num_threads(1)

    # Decoding: the model's own output, and exact maps for every representation.
    crop = (rng.random((1, 128, 128, 3)) * 255).astype(np.uint8)
    mask_p, maps = model.forward(crop)
    dec = {f"{cfg.representation}_on_model_output_ms": round(_median_s(
        lambda: decode(cfg.representation, maps[0], cfg.n_keypoints, mask_p[0] > 0.5),
        args.reps) * 1e3, 2)}
    g = TubeGeometry()
    P = g.keypoints(cfg.scheme).p_tube
    K = intrinsics_from_fovy(58, 640, 480)
    T = make_T(np.array([[0, 1.0, 0], [0, 0, 1.0], [1.0, 0, 0]]).T, [0.02, 0.01, 0.35])
    uv = project_cam(K, transform_points(T, P))
    kp_crop = (uv - uv.mean(0)) * 0.5 + 64
    msk = np.zeros((128, 128), bool)
    msk[30:98, 55:73] = True
    for r in REPRESENTATIONS:
        m = encode(r, kp_crop, 128, msk)
        dec[f"{r}_exact_ms"] = round(_median_s(lambda m=m, r=r: decode(r, m, len(P), msk),
                                               args.reps) * 1e3, 2)
    res["decode"] = dec
    noisy = uv + rng.normal(0, 0.5, uv.shape)
    res["pnp_ms"] = round(_median_s(lambda: solve_pnp(noisy, K, P), args.reps) * 1e3, 3)
    Kn = intrinsics_from_fovy(45, 1280, 960)
    R = np.array([[0, -1.0, 0], [-0.57, 0, -0.82], [0.82, 0, -0.57]]).T
    left = CameraModel("l", Kn, make_T(R, [0, 0.1, 1.0]), 1280, 960)
    right = CameraModel("r", Kn, make_T(R, [0, -0.1, 1.0]), 1280, 960)
    Tw = make_T(np.array([[0, 0, 1.0], [0, 1.0, 0], [-1.0, 0, 0]]).T, [1.3, 0.0, 0.01])
    uvs = []
    for cam in (left, right):
        Tc = cam.T_cam_world @ Tw
        uvs.append(project_cam(Kn, transform_points(Tc, P)) + rng.normal(0, 0.3, uv.shape))
    res["stereo_ms"] = round(_median_s(lambda: solve_stereo(uvs[0], uvs[1], left, right, P),
                                       max(5, args.reps // 3)) * 1e3, 2)

    res["pnp_solvers"] = compare_solvers(g, cfg.scheme)

    train = {}
    for r in REPRESENTATIONS:
        for threads in (1, 2):
            torch.set_num_threads(threads)
            net = KeypointUNet(UNetConfig.for_scheme(r, cfg.scheme))
            opt = torch.optim.Adam(net.parameters(), 2e-4, betas=(0.5, 0.999))
            xb = torch.rand(32, 3, 128, 128)
            target = torch.rand(32, net.config.out_channels, 128, 128)

            def step(net=net, opt=opt, xb=xb, target=target):
                loss = torch.nn.functional.mse_loss(net(xb), target)
                opt.zero_grad()
                loss.backward()
                opt.step()

            s = _median_s(step, 5)
            train[f"{r}_{threads}_threads_crops_per_s"] = round(32 / s, 1)
    res["training"] = train
    print(json.dumps(res, indent=1))
    if args.json:
        args.json.write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
