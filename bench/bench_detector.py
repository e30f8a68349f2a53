"""Stage-1 benchmark: detector latency per frame (torch and ONNX Runtime), size, memory,
training throughput.

    python bench/bench_detector.py [--weights CKPT] [--reps 30] [--json out/bench_detector.json]

Latency is per NavCam frame (1280 x 960) end to end: letterbox, network, decoding,
OpenCV NMS; and the network alone, with 1 and 2 threads. ONNX Runtime runs the same
network exported with ``torch.onnx.export`` (needs ``pip install onnx onnxruntime
onnxscript``; skipped with a note when they are missing). Memory is the process's
resident set before loading the model and its peak after the timed runs. Training
throughput is frames/s of forward + loss + backward + Adam on letterboxed frames
with boxes, batch 16. Reports medians; this machine is noisy.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parent))
from bench_keypoints import _median_s  # noqa: E402


def _rss_mb(field: str = "VmRSS") -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024
    return float("nan")


def onnx_latency(net, canvas_hw: tuple[int, int], reps: int) -> dict:
    try:
        import onnxruntime as ort
    except ImportError as exc:
        return {"note": f"ONNX Runtime not installed ({exc}); pip install onnx onnxruntime "
                        "onnxscript"}
    x = torch.rand(1, 3, *canvas_hw)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "detector.onnx"
        try:
            torch.onnx.export(net.eval(), (x,), str(path), input_names=["image"],
                              output_names=["raw"], dynamo=True)
        except Exception as exc:  # exporter missing or failing: report, do not fail
            return {"note": f"export failed: {type(exc).__name__}: {str(exc)[:200]}"}
        out = {}
        ref = net(x).detach().numpy()
        for threads in (1, 2):
            so = ort.SessionOptions()
            so.intra_op_num_threads = threads
            so.inter_op_num_threads = 1
            sess = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
            xn = x.numpy()
            got = sess.run(None, {"image": xn})[0]
            out["max_abs_diff_vs_torch"] = float(np.abs(got.reshape(ref.shape) - ref).max())
            out[f"network_ms_{threads}_threads"] = round(
                1000 * _median_s(lambda s=sess, xn=xn: s.run(None, {"image": xn}), reps), 2)
    return out


def main() -> None:
    from perception.defaults import DETECTOR_WEIGHTS
    from perception.detector.model import TubeDetector
    from perception.detector.train import yolo_loss
    from perception.training import n_parameters

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, default=DETECTOR_WEIGHTS)
    ap.add_argument("--reps", type=int, default=30)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()

    rss0 = _rss_mb()
    det = TubeDetector.load(args.weights)
    S = det.config.input_size
    rng = np.random.default_rng(0)
    frames = {"navcam": rng.integers(0, 255, (960, 1280, 3), dtype=np.uint8),
              "wrist": rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)}
    res: dict = {"weights": str(args.weights), "config": det.config.to_json(),
                 "n_parameters": n_parameters(det.net),
                 "weights_mb": round(args.weights.stat().st_size / 2**20, 2)}
    for cam, frame in frames.items():
        canvas = det.network_input(frame)[0]
        res[f"{cam}_network_input"] = list(canvas.shape[:2])
        x = torch.from_numpy(canvas).permute(2, 0, 1)[None].float() / 255
        for threads in (1, 2):
            torch.set_num_threads(threads)
            res[f"{cam}_frame_ms_{threads}_threads"] = round(1000 * _median_s(
                lambda f=frame: det.detect(f), args.reps), 2)
            with torch.inference_mode():
                res[f"{cam}_network_ms_{threads}_threads"] = round(1000 * _median_s(
                    lambda x=x: det.net(x), args.reps), 2)
        res[f"{cam}_resize_pad_ms"] = round(1000 * _median_s(
            lambda f=frame: det.network_input(f), args.reps), 2)
        torch.set_num_threads(2)
        res[f"{cam}_onnxruntime"] = onnx_latency(det.net, canvas.shape[:2], args.reps)
    res["rss_before_model_mb"] = round(rss0, 1)
    res["peak_rss_after_inference_mb"] = round(_rss_mb("VmHWM"), 1)

    # Training throughput on synthetic letterboxed frames with a few boxes each.
    net = type(det.net)(det.config)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    B = 16
    xb = torch.rand(B, 3, S, S)
    targets = []
    for _ in range(B):
        c = rng.uniform(40, S - 40, (2, 2))
        wh = rng.uniform(8, 60, (2, 2))
        targets.append((np.column_stack([c - wh / 2, c + wh / 2]).astype(np.float32),
                        np.zeros(2, bool)))

    def step() -> None:
        loss, _ = yolo_loss(net(xb), net.anchors, targets)
        opt.zero_grad()
        loss.backward()
        opt.step()

    for threads in (1, 2):
        torch.set_num_threads(threads)
        t = _median_s(step, max(3, args.reps // 6))
        res[f"train_frames_per_s_{threads}_threads"] = round(B / t, 1)
    print(json.dumps(res, indent=1))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    main()
