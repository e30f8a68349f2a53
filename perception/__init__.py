"""fetchbench's perception: the two-stage tube pose estimator (detector, keypoint U-Net, PnP).

Perception works on images and camera models alone (:class:`sim.CameraModel`);
it never reads simulator state. Ground truth reaches it only for training
and evaluation.

Layout, by concept (a module imports only those listed above it; importing the package
imports none of them)::

    defaults.py      one definition per default (weights, detector threshold and width,
                     keypoint epochs); torch-free, imported by the CLI and the oracle path
    cameras.py       camera codes and groups as the data sets store them
    figures.py       matplotlib without a display, figures written atomically
    crops.py         crops and their intrinsics (K_crop = A K)
    pose.py          PnP + RANSAC, refinement, stereo, pose errors
    estimate.py      Observation and TubeEstimate: what every estimator takes and returns
    uncertainty.py   covariances of estimates, their calibration, agreement and fusion
    ground.py        the perceived ground: an elevation map from the NavCam stereo pair
    shards.py        sharded rendered data sets: generation, resume, loading, seed ranges
    checkpoint.py    the checkpoint format both models share: loading, WeightsError, atomic save
    training.py      the one training loop: resume, lr schedule, epochs, checkpoints, curves
    detector/        stage 1: model, data, train, evaluate
    keypoints/       stage 2: model, unet, encodings, data, train, evaluate, compare
    two_stage.py     the estimator on top of both: detector -> keypoints -> PnP / stereo
    bop.py, bop_eval.py, coco.py
                     data at the edges: BOP and COCO export, and evaluation on them
"""
