"""The keypoint U-Net is the paper's, and a tiny training run on rendered crops learns."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from perception.keypoints.unet import KeypointUNet, UNetConfig


def test_layers_match_the_paper():
    net = KeypointUNet(UNetConfig.for_scheme("color", "paper8"))
    enc = [net.e1, net.e2, net.e3, net.e4]
    dec = [net.d1, net.d2, net.d3]
    assert [m[0].out_channels for m in enc] == [16, 32, 64, 128]
    assert [m[0].out_channels for m in dec] == [64, 32, 16]
    for m in [*enc, *dec, nn.Sequential(net.out)]:
        conv = m[0]
        assert conv.kernel_size == (4, 4) and conv.stride == (2, 2)
    assert all(isinstance(m[-1], nn.LeakyReLU) and m[-1].negative_slope == 0.2 for m in enc)
    assert all(isinstance(m[-1], nn.ReLU) and any(isinstance(x, nn.Dropout) and x.p == 0.5
                                                   for x in m) for m in dec)
    # Skips concatenate: each decoder stage after the first reads its input plus the skip.
    assert net.d2[0].in_channels == 64 + 64 and net.d3[0].in_channels == 32 + 32
    assert net.out.in_channels == 16 + 16
    x = torch.rand(2, 3, 128, 128)
    shapes = []
    h = x
    for m in enc:
        h = m(h)
        shapes.append(tuple(h.shape[1:]))
    assert shapes == [(16, 64, 64), (32, 32, 32), (64, 16, 16), (128, 8, 8)]
    assert net(x).shape == (2, 1 + 8 * 3, 128, 128)


@pytest.mark.parametrize("representation,channels", [("heatmap", 1 + 7), ("color", 1 + 21),
                                                     ("masked_color", 1 + 21)])
def test_outputs_mask_plus_representation(representation, channels):
    cfg = UNetConfig.for_scheme(representation, "axis")
    assert cfg.out_channels == channels


def test_init_is_normal_0_02_and_width_scales_filters():
    torch.manual_seed(0)
    net = KeypointUNet(UNetConfig.for_scheme("color", "axis"))
    w = torch.cat([m.weight.detach().flatten() for m in net.modules()
                   if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d))])
    assert abs(float(w.mean())) < 1e-3 and float(w.std()) == pytest.approx(0.02, rel=0.05)
    half = KeypointUNet(UNetConfig.for_scheme("color", "axis", width=0.5))
    assert half.e4[0].out_channels == 64
    with pytest.raises(ValueError, match="scheme"):
        UNetConfig("color", "corners", 8)


def test_tiny_training_on_rendered_crops_lowers_the_loss(renderer, tmp_path):
    from fetch_tasks.views import wrist_look_qs
    from perception.keypoints.data import load, render_scene_crops, write_crop_shard
    from perception.keypoints.train import TrainOptions, train
    from perception.shards import Chunk

    records = render_scene_crops("nominal", 11, renderer, wrist_poser=wrist_look_qs, n_wrist=3)
    records += render_scene_crops("multi_tube", 12, renderer, wrist_poser=wrist_look_qs,
                                  n_wrist=3)
    assert len(records) >= 12
    write_crop_shard(tmp_path, Chunk("mix", (11, 12)), records)
    (tmp_path / "dataset.json").write_text("{}")
    assert len(load(tmp_path)) == len(records)
    hist = train(tmp_path, tmp_path / "k.pt",
                 TrainOptions(representation="color", epochs=6, batch_size=8, lr=1e-3,
                              val_fraction=0.0, threads=1), progress=False)
    losses = [h["train_loss"] for h in hist]
    assert losses[-1] < 0.8 * losses[0], losses
    assert (tmp_path / "k.png").exists()
    # Resume continues the history instead of starting over.
    hist2 = train(tmp_path, tmp_path / "k.pt",
                  TrainOptions(representation="color", epochs=7, batch_size=8, lr=1e-3,
                               val_fraction=0.0, threads=1), resume=True, progress=False)
    assert len(hist2) == 7
    assert [h["train_loss"] for h in hist2[:6]] == losses  # resumed, not restarted


def test_early_stopping_on_a_dev_set_keeps_the_best_epoch(renderer, tmp_path):
    import numpy as np
    import torch

    from fetch_tasks.views import wrist_look_qs
    from perception.keypoints.data import load, render_scene_crops, write_crop_shard
    from perception.keypoints.train import TrainOptions, mars_photometric, train
    from perception.shards import Chunk

    for name, seed in (("train", 13), ("dev", 100013)):
        folder = tmp_path / name
        recs = render_scene_crops("nominal", seed, renderer, wrist_poser=wrist_look_qs,
                                  n_wrist=2)
        write_crop_shard(folder, Chunk("nominal", (seed,)), recs)
        (folder / "dataset.json").write_text(
            f'{{"kind": "keypoints", "seed_ranges": [[{seed}, {seed + 1}]]}}')
    opts = TrainOptions(representation="heatmap", epochs=8, batch_size=4, lr=3e-3,
                        patience=2, threads=1, photometric="mars")
    hist = train(tmp_path / "train", tmp_path / "k.pt", opts, val_data=tmp_path / "dev",
                 progress=False)
    errs = [h["val_keypoint_error_px_median"] for h in hist]
    ckpt = torch.load(tmp_path / "k.pt", weights_only=True)
    best = int(np.argmin(errs)) + 1
    assert ckpt["best_epoch"] == best
    assert len(hist) == len(errs) <= 8 and (len(hist) == 8 or len(hist) - best == 2)
    assert ckpt["train_seeds"] == [[13, 14]] and ckpt["val_seeds"] == [[100013, 100014]]
    assert ckpt["n_val"] == len(load(tmp_path / "dev"))
    # Fine-tuning (--init) starts from the kept weights: at a negligible learning rate its
    # one epoch validates as the best epoch did, and it records where it started.
    from perception.checkpoint import WeightsError

    tuned = train(tmp_path / "dev", tmp_path / "ft.pt",
                  TrainOptions(representation="heatmap", epochs=1, batch_size=4, lr=1e-12,
                               threads=1, init=str(tmp_path / "k.pt")),
                  val_data=tmp_path / "train", progress=False)
    ft = torch.load(tmp_path / "ft.pt", weights_only=True)
    assert ft["init"]["path"] == str(tmp_path / "k.pt") and ft["init"]["epochs"] == len(hist)
    assert ft["train_seeds"] == [[13, 14], [100013, 100014]]  # its own and its start's
    assert ft["state_dict"].keys() == ckpt["state_dict"].keys()
    start = train(tmp_path / "dev", tmp_path / "ft0.pt",
                  TrainOptions(representation="heatmap", epochs=1, batch_size=4, lr=1e-12,
                               threads=1), val_data=tmp_path / "train", progress=False)
    assert tuned[0]["val_loss"] < start[0]["val_loss"]  # not a random start
    with pytest.raises(WeightsError, match="--repr"):
        train(tmp_path / "dev", tmp_path / "x.pt",
              TrainOptions(representation="color", epochs=1, threads=1,
                           init=str(tmp_path / "k.pt")), progress=False)
    # A run resumed with another map loss is refused, not continued on a mixed loss.
    from sim.errors import ResumeError

    masked = dict(representation="masked_color", batch_size=4, lr=1e-3, threads=1)
    train(tmp_path / "dev", tmp_path / "m.pt", TrainOptions(epochs=1, map_loss="mask", **masked),
          progress=False)
    with pytest.raises(ResumeError, match="map_loss 'mask', not 'image'"):
        train(tmp_path / "dev", tmp_path / "m.pt", TrainOptions(epochs=2, **masked),
              resume=True, progress=False)
    resumed = train(tmp_path / "dev", tmp_path / "m.pt",
                    TrainOptions(epochs=2, map_loss="mask", **masked), resume=True,
                    progress=False)
    assert [h["epoch"] for h in resumed] == [1, 2]
    # The hard scenarios' augmentation keeps images in range and changes them.
    x = torch.rand(6, 3, 32, 32)
    y = mars_photometric(x, np.random.default_rng(0))
    assert y.shape == x.shape and float(y.min()) >= 0 and float(y.max()) <= 1
    assert not torch.allclose(x, y)


def test_the_mask_map_loss_counts_the_tubes_pixels_only():
    from perception.keypoints.encodings import encode_batch
    from perception.keypoints.train import MAP_LOSS_DILATE_PX, TrainOptions, loss_fn

    S, N = 32, 2
    mask = torch.zeros(1, S, S, dtype=torch.bool)
    mask[0, 14:18, 4:28] = True  # a lying tube
    kp = torch.tensor([[[5.0, 16.0], [27.0, 16.0]]])
    out = torch.zeros(1, 1 + 3 * N, S, S)
    out[:, 0] = torch.where(mask, 20.0, -20.0)  # the mask is right
    out[:, 1:] = encode_batch("masked_color", kp, S, mask)  # so are the maps

    def maps_loss(o, map_loss):
        return loss_fn(o, mask, kp, "masked_color", map_loss)[2]

    assert maps_loss(out, "mask") == pytest.approx(0.0, abs=1e-9)
    far = out.clone()
    far[:, 1:, :5] = 1.0  # wrong far from the tube: only the image loss sees it
    assert maps_loss(far, "mask") == pytest.approx(0.0, abs=1e-9)
    assert maps_loss(far, "image") > 0.01
    near = out.clone()
    near[:, 1:, 18 + MAP_LOSS_DILATE_PX - 1] = 1.0  # just past the outline: counted
    on = out.clone()
    on[:, 1:, 15] = 1.0
    assert maps_loss(near, "mask") > 0.01 and maps_loss(on, "mask") > maps_loss(on, "image")
    with pytest.raises(ValueError, match="masked_color"):
        TrainOptions(representation="color", map_loss="mask")
    with pytest.raises(ValueError, match="map_loss"):
        TrainOptions(representation="masked_color", map_loss="tube")
