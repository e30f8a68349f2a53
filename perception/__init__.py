"""fetchbench's perception: the two-stage tube pose estimator (detector, keypoint U-Net, PnP).

Perception works on images and camera models alone (:class:`sim.CameraModel`);
it never reads simulator state. Ground truth reaches it only for training
and evaluation.
"""
