"""The tube's pose from 2D keypoints: PnP + RANSAC, refinement, stereo, and pose metrics.

Works on keypoints and a camera model only. Model points come from
:class:`sim.tube.TubeGeometry` in its canonical frame, where the roll about
the axis is fixed by the viewer (+Y away from the camera): every model point
then lies in the tube's y = 0 plane, and the estimate is canonicalised the
same way, so roll is never a source of error.

A thin planar target seen nearly face-on has two PnP minima that differ in
the axis's tilt out of the image plane (IPPE's ambiguity). :func:`solve_pnp`
refines both candidates and keeps the better reprojection; with the NavCam
pair, :func:`solve_stereo` triangulates matched keypoints and refines one pose
against both views, which removes the ambiguity.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import least_squares

from sim.camera import CameraModel, project_cam
from sim.transforms import axis_angle_deg, make_T, transform_points
from sim.tube import TubeGeometry, canonical_T_world_tube

PNP_SOLVERS: dict[str, int] = {
    "sqpnp": cv2.SOLVEPNP_SQPNP,
    "epnp": cv2.SOLVEPNP_EPNP,
    "iterative": cv2.SOLVEPNP_ITERATIVE,
}
"""RANSAC minimal solvers by name; ``sqpnp`` measured best (see docs/keypoints.md)."""
DEFAULT_SOLVER = "sqpnp"

RANSAC_REPROJ_PX = 3.0
"""Inlier threshold in the pixels of the image the keypoints are given in."""
RANSAC_ITERATIONS = 200
MIN_KEYPOINTS = 4
NO_DIST = np.zeros(5)


@dataclass(frozen=True)
class PoseEstimate:
    """A tube pose in a camera frame.

    Attributes:
        T_cam_tube: (4, 4) canonical pose (+Y away from the camera).
        centre_cam: (3,) metres.
        axis_cam: (3,) unit, toward the seal end.
        n_inliers: keypoints that agree with the pose.
        reprojection_px: RMS reprojection error over the inliers.
        confidence: in [0, 1].
        inliers: (N,) bool over the input keypoints.
    """

    T_cam_tube: np.ndarray
    n_inliers: int
    reprojection_px: float
    confidence: float
    inliers: np.ndarray = field(repr=False)
    cov_centre_cam: np.ndarray | None = field(default=None, repr=False)
    cov_axis_cam: np.ndarray | None = field(default=None, repr=False)

    def covariance_in_world(self, T_world_cam: np.ndarray
                            ) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(3, 3) covariances of the centre (m²) and of the unit axis in the world frame."""
        R = np.asarray(T_world_cam, float)[:3, :3]
        return tuple(None if c is None else R @ c @ R.T
                     for c in (self.cov_centre_cam, self.cov_axis_cam))

    @property
    def centre_cam(self) -> np.ndarray:
        return self.T_cam_tube[:3, 3].copy()

    @property
    def axis_cam(self) -> np.ndarray:
        return self.T_cam_tube[:3, 2].copy()

    def in_world(self, T_world_cam: np.ndarray) -> np.ndarray:
        return T_world_cam @ self.T_cam_tube


def canonical_T_cam_tube(T_cam_tube: np.ndarray) -> np.ndarray:
    """Re-rolls a camera-frame tube pose so its +Y points away from the camera."""
    return canonical_T_world_tube(T_cam_tube, np.zeros(3))


def _T_from(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    return make_T(cv2.Rodrigues(np.asarray(rvec, float).reshape(3, 1))[0],
                  np.asarray(tvec, float).reshape(3))


def _reproj(T: np.ndarray, K: np.ndarray, p_tube: np.ndarray) -> np.ndarray:
    return project_cam(K, transform_points(T, p_tube))


def solve_pnp(uv_px: np.ndarray, K: np.ndarray, p_tube: np.ndarray,
              weights: np.ndarray | None = None, *, solver: str = DEFAULT_SOLVER,
              reproj_px: float = RANSAC_REPROJ_PX, min_weight: float = 0.05,
              seed: int = 0, image_size: tuple[int, int] | None = None,
              keypoint_sigma_px: float = 1.0) -> PoseEstimate | None:
    """Pose of the tube from keypoints in one image.

    Args:
        uv_px: (N, 2) keypoints in the image of ``K`` (nan = missing).
        K: (3, 3) intrinsics (a crop's ``K`` works as well as the frame's).
        p_tube: (N, 3) model points of the scheme (canonical tube frame).
        weights: (N,) decoder confidences; points under ``min_weight`` are dropped.
        solver: a key of :data:`PNP_SOLVERS` for RANSAC's minimal solutions.
        reproj_px: RANSAC inlier threshold.
        keypoint_sigma_px: the keypoints' noise the covariance assumes at least
            (:func:`pose_covariance`).
        image_size: (width, height) of the image the keypoints come from; when given, a
            pose whose model does not reproject mostly inside it, or reprojects far
            smaller or larger than it, is implausible for a crop cut around the tube and
            is rejected (see :func:`plausible_in_crop`).

    Returns:
        The pose, or None when fewer than :data:`MIN_KEYPOINTS` usable points remain
        or no solution agrees with them.
    """
    if solver not in PNP_SOLVERS:
        raise ValueError(f"unknown PnP solver {solver!r}; allowed: {', '.join(PNP_SOLVERS)}")
    uv = np.asarray(uv_px, float).reshape(-1, 2)
    w = np.ones(len(uv)) if weights is None else np.asarray(weights, float)
    use = np.isfinite(uv).all(axis=1) & (w >= min_weight)
    idx = np.flatnonzero(use)
    if len(idx) < MIN_KEYPOINTS:
        return None
    obj = np.ascontiguousarray(p_tube[idx], np.float64)
    img = np.ascontiguousarray(uv[idx], np.float64)
    K = np.asarray(K, float)
    if np.ptp(img, axis=0).max() < 1.0:
        return None  # all keypoints on one pixel: no pose in them
    cv2.setRNGSeed(seed)
    try:
        ok, rvec, tvec, inl = cv2.solvePnPRansac(
            obj, img, K, NO_DIST, iterationsCount=RANSAC_ITERATIONS,
            reprojectionError=reproj_px, confidence=0.999, flags=PNP_SOLVERS[solver])
    except cv2.error:  # degenerate configurations (e.g. SQPnP's variance check)
        ok, rvec, tvec, inl = False, None, None, None
    if ok and inl is not None and len(inl) >= MIN_KEYPOINTS:
        inl = inl.reshape(-1)
    else:
        # OpenCV 5's RANSAC gives up on some clean, strongly tilted views of this
        # thin target; with at most 8 points, try every subset missing <= 2 instead.
        found = _consensus_by_subsets(obj, img, K, reproj_px, PNP_SOLVERS[solver])
        if found is None:
            return None
        rvec, tvec, inl = found
    candidates = [(rvec, tvec)]
    # The planar twin (IPPE gives both minima) competes after refinement.
    try:
        n, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj[inl], img[inl], K, NO_DIST,
                                                  flags=cv2.SOLVEPNP_IPPE)
        candidates += list(zip(rvecs[:n], tvecs[:n], strict=True))
    except cv2.error:
        pass
    best = None
    for r0, t0 in candidates:
        if float(np.asarray(t0).reshape(3)[2]) <= 0:
            continue
        try:
            r, t = cv2.solvePnPRefineLM(obj[inl], img[inl], K, NO_DIST, r0.copy(), t0.copy())
        except cv2.error:
            continue
        T = _T_from(r, t)
        res = np.linalg.norm(_reproj(T, K, obj[inl]) - img[inl], axis=1)
        rms = float(np.sqrt(np.mean(res**2)))
        if T[2, 3] > 0 and (best is None or rms < best[1] - 1e-9):
            best = (T, rms)
    if best is None:
        return None
    T, rms = best
    if image_size is not None and not plausible_in_crop(T, K, p_tube, image_size):
        return None
    # Final inliers over all usable points with the refined pose.
    res_all = np.linalg.norm(_reproj(T, K, obj) - img, axis=1)
    inliers = np.zeros(len(uv), bool)
    inliers[idx[res_all <= reproj_px]] = True
    keep = res_all <= reproj_px

    def residuals(x: np.ndarray) -> np.ndarray:
        return (_reproj(_T_from(x[:3], x[3:]), K, obj[keep]) - img[keep]).ravel()

    cov_c, cov_a = pose_covariance(residuals, _x_from(T), sigma_floor_px=keypoint_sigma_px)
    return PoseEstimate(canonical_T_cam_tube(T), int(inliers.sum()), rms,
                        pose_confidence(int(inliers.sum()), len(uv), rms, w[inliers]), inliers,
                        cov_c, cov_a)


def _x_from(T: np.ndarray) -> np.ndarray:
    return np.concatenate([cv2.Rodrigues(np.ascontiguousarray(T[:3, :3]))[0].ravel(),
                           T[:3, 3]])


def pose_covariance(residuals, x: np.ndarray, *, sigma_floor_px: float = 1.0,
                    eps: float = 1e-6) -> tuple[np.ndarray | None, np.ndarray | None]:
    """First-order covariances of a pose fitted to keypoints: of its centre (3, 3) and of
    its unit axis (3, 3), in the frame the pose ``x = (rvec, t)`` is expressed in.

    ``Σ_x = σ² (JᵀJ)⁺`` with ``J`` the (numerical) Jacobian of the pixel residuals at
    the solution and ``σ²`` the residuals' variance
    corrected for the 6 fitted parameters, at least ``sigma_floor_px`` ² (a fit through
    few points, after RANSAC dropped the worst, can reach a residual near zero that says
    nothing about the keypoints' real scatter);
    then propagated to the centre (``t``) and to the axis (``R[:, 2]``). It describes
    the keypoints' noise, not their outliers (a keypoint at the wrong end): the loop
    calibrates it on development seeds (:mod:`perception.uncertainty`).

    Returns:
        (cov_centre, cov_axis), or (None, None) when there are too few residuals.
    """
    x = np.asarray(x, float)
    r0 = residuals(x)
    m = len(r0)
    if m <= 6 or not np.isfinite(r0).all():
        return None, None
    J = np.empty((m, 6))
    for k in range(6):
        dx = np.zeros(6)
        dx[k] = eps
        J[:, k] = (residuals(x + dx) - residuals(x - dx)) / (2 * eps)
    dof = max(m - 6, 1)
    sigma2 = max(float(np.sum(r0**2)) / dof, sigma_floor_px**2)
    cov_x = sigma2 * np.linalg.pinv(J.T @ J, rcond=1e-10)
    # Axis R(rvec)[:, 2] against the rotation vector, numerically.
    Ja = np.empty((3, 3))
    for k in range(3):
        dx = np.zeros(3)
        dx[k] = eps
        Ja[:, k] = (cv2.Rodrigues(x[:3] + dx)[0][:, 2] - cv2.Rodrigues(x[:3] - dx)[0][:, 2]) \
            / (2 * eps)
    cov_a = Ja @ cov_x[:3, :3] @ Ja.T
    return cov_x[3:, 3:].copy(), cov_a


def plausible_in_crop(T_cam_tube: np.ndarray, K: np.ndarray, p_tube: np.ndarray,
                      image_size: tuple[int, int]) -> bool:
    """True when the posed model reprojects into the image at a sensible size.

    A crop is cut around the tube with a margin, so the tube's reprojected extent
    must be between 15 % and 160 % of the crop side and 80 % of its keypoints must land
    within a quarter-crop of the border.
    """
    W, H = image_size
    uv = _reproj(T_cam_tube, K, p_tube)
    if not np.isfinite(uv).all():
        return False
    inside = (uv[:, 0] > -0.25 * W) & (uv[:, 0] < 1.25 * W) & (uv[:, 1] > -0.25 * H) & \
        (uv[:, 1] < 1.25 * H)
    extent = float(np.max(np.ptp(uv, axis=0)))
    return bool(inside.mean() >= 0.8 and 0.15 * max(W, H) <= extent <= 1.6 * max(W, H))


def _consensus_by_subsets(obj: np.ndarray, img: np.ndarray, K: np.ndarray, reproj_px: float,
                          flag: int):
    """Largest consensus among solutions from all points and all subsets missing one or two."""
    from itertools import combinations

    n = len(obj)
    best = None
    for k_out in range(0, min(2, n - MIN_KEYPOINTS) + 1):
        for out in combinations(range(n), k_out):
            keep = np.setdiff1d(np.arange(n), out)
            try:
                ok, rvec, tvec = cv2.solvePnP(obj[keep], img[keep], K, NO_DIST, flags=flag)
            except cv2.error:
                continue
            if not ok or tvec[2, 0] <= 0:
                continue
            res = np.linalg.norm(_reproj(_T_from(rvec, tvec), K, obj) - img, axis=1)
            inl = np.flatnonzero(res <= reproj_px)
            if len(inl) >= MIN_KEYPOINTS and (best is None or len(inl) > len(best[2])):
                best = (rvec, tvec, inl)
        if best is not None and len(best[2]) >= n - k_out:
            break
    return best


def pose_confidence(n_inliers: int, n_total: int, rms_px: float,
                    keypoint_conf: np.ndarray) -> float:
    """In [0, 1]: inlier share x decoder confidence x a reprojection term (1 px -> 0.8)."""
    if n_inliers == 0:
        return 0.0
    kc = float(np.mean(keypoint_conf)) if len(keypoint_conf) else 0.0
    return float(np.clip(n_inliers / n_total * kc * np.exp(-0.22 * rms_px**2 / 1.0), 0, 1))


# -- stereo -----------------------------------------------------------------------------
def triangulate(uv_left: np.ndarray, uv_right: np.ndarray, cam_left: CameraModel,
                cam_right: CameraModel) -> np.ndarray:
    """(N, 3) world points from matched (N, 2) pixels of two calibrated cameras (DLT)."""
    P_l = cam_left.K @ cam_left.T_cam_world[:3]
    P_r = cam_right.K @ cam_right.T_cam_world[:3]
    X = cv2.triangulatePoints(P_l, P_r, np.asarray(uv_left, float).T.copy(),
                              np.asarray(uv_right, float).T.copy())
    return (X[:3] / X[3]).T


def solve_stereo(uv_left: np.ndarray, uv_right: np.ndarray, cam_left: CameraModel,
                 cam_right: CameraModel, p_tube: np.ndarray,
                 w_left: np.ndarray | None = None, w_right: np.ndarray | None = None, *,
                 reproj_px: float = RANSAC_REPROJ_PX) -> tuple[np.ndarray, dict] | None:
    """The tube's world pose from the keypoints of both NavCams.

    Triangulates the keypoints seen in both views, aligns the model to them
    (Kabsch) for a start, compares that with each view's PnP, and refines the
    best start against the reprojections in both images (robust Huber loss).

    Returns:
        (T_world_tube canonical for the left camera, details) or None.
    """
    uv_l = np.asarray(uv_left, float)
    uv_r = np.asarray(uv_right, float)
    n = len(p_tube)
    wl = np.ones(n) if w_left is None else np.asarray(w_left, float)
    wr = np.ones(n) if w_right is None else np.asarray(w_right, float)
    ok_l = np.isfinite(uv_l).all(axis=1) & (wl >= 0.05)
    ok_r = np.isfinite(uv_r).all(axis=1) & (wr >= 0.05)
    both = ok_l & ok_r
    starts: list[tuple[str, np.ndarray]] = []
    if both.sum() >= 3:
        X = triangulate(uv_l[both], uv_r[both], cam_left, cam_right)
        T = _kabsch(p_tube[both], X)
        if T is not None:
            starts.append(("triangulation", T))
    for name, uv, w, cam in (("pnp_left", uv_l, wl, cam_left), ("pnp_right", uv_r, wr, cam_right)):
        est = solve_pnp(uv, cam.K, p_tube, w, reproj_px=reproj_px)
        if est is not None:
            starts.append((name, est.in_world(cam.T_world_cam)))
    if not starts:
        return None

    def residuals(x: np.ndarray) -> np.ndarray:
        T = _T_from(x[:3], x[3:])
        out = []
        for uv, ok, cam in ((uv_l, ok_l, cam_left), (uv_r, ok_r, cam_right)):
            T_cam = canonical_T_cam_tube(cam.T_cam_world @ T)
            out.append((_reproj(T_cam, cam.K, p_tube[ok]) - uv[ok]).ravel())
        # A point behind a camera has no projection: a large, finite residual instead.
        return np.nan_to_num(np.concatenate(out), nan=1e3, posinf=1e3, neginf=-1e3)

    def huber(r: np.ndarray) -> float:
        a = np.abs(r) / (reproj_px / 2)
        return float(np.sum(np.where(a <= 1, a**2, 2 * a - 1)))

    # Refine only the start that already agrees best with both views (one solve, not three).
    scored = []
    for name, T0 in starts:
        if np.isfinite(T0).all():
            x0 = np.concatenate([cv2.Rodrigues(T0[:3, :3])[0].ravel(), T0[:3, 3]])
            scored.append((huber(residuals(x0)), name, x0))
    if not scored:
        return None
    _, name, x0 = min(scored, key=lambda c: c[0])
    sol = least_squares(residuals, x0, loss="huber", f_scale=reproj_px / 2, max_nfev=100)
    x = sol.x
    r = sol.fun.reshape(-1, 2)
    rms = float(np.sqrt(np.mean(np.sum(r**2, axis=1))))
    T = canonical_T_world_tube(_T_from(x[:3], x[3:]), cam_left.centre_world)
    inl = np.linalg.norm(r, axis=1) <= reproj_px
    total = int(ok_l.sum() + ok_r.sum())
    conf = pose_confidence(int(inl.sum()), max(total, 1), rms,
                           np.concatenate([wl[ok_l], wr[ok_r]])[inl])
    inl2 = np.repeat(inl, 2)
    cov_c, cov_a = pose_covariance(lambda z: residuals(z)[inl2], x)
    return T, {"start": name, "reprojection_px": rms, "n_inliers": int(inl.sum()),
               "n_both": int(both.sum()), "confidence": conf, "cov_centre_world": cov_c,
               "cov_axis_world": cov_a}


def _kabsch(p_model: np.ndarray, p_world: np.ndarray) -> np.ndarray | None:
    """Rigid T_world_model minimising squared distances (no scale)."""
    if not np.isfinite(p_world).all():
        return None
    cm, cw = p_model.mean(axis=0), p_world.mean(axis=0)
    H = (p_model - cm).T @ (p_world - cw)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return make_T(R, cw - R @ cm)


# -- metrics ----------------------------------------------------------------------------
def is_flipped(a_est: np.ndarray, a_true: np.ndarray) -> bool:
    """True when the estimate points its seal end the wrong way."""
    return float(np.dot(a_est, a_true)) < 0


def model_points(geometry: TubeGeometry, n_theta: int = 16) -> np.ndarray:
    """Surface vertices used by ADD-S and MSSD (tube frame)."""
    v = np.concatenate([geometry.body_mesh(n_theta).vertices, geometry.cap_mesh(n_theta).vertices])
    return np.unique(np.round(v, 6), axis=0)


def add_s_m(T_est: np.ndarray, T_true: np.ndarray, pts: np.ndarray) -> float:
    """ADD-S: mean distance from each estimated model point to the closest true one."""
    from scipy.spatial import cKDTree

    pe = transform_points(T_est, pts)
    pt = transform_points(T_true, pts)
    d, _ = cKDTree(pt).query(pe)
    return float(np.mean(d))


def mssd_m(T_est: np.ndarray, T_true: np.ndarray, pts: np.ndarray, n_sym: int = 36) -> float:
    """BOP's MSSD with the continuous symmetry about Z declared (discretised, as BOP does):
    min over symmetry rotations S of max over points of |T_est p - T_true S p|."""
    pe = transform_points(T_est, pts)
    best = np.inf
    for a in np.linspace(0, 2 * np.pi, n_sym, endpoint=False):
        c, s = np.cos(a), np.sin(a)
        S = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
        pt = pts @ (T_true[:3, :3] @ S).T + T_true[:3, 3]
        best = min(best, float(np.max(np.linalg.norm(pe - pt, axis=1))))
    return best


def mspd_px(T_cam_est: np.ndarray, T_cam_true: np.ndarray, pts: np.ndarray, K: np.ndarray,
            n_sym: int = 36) -> float:
    """BOP's MSPD with the continuous symmetry about Z declared: min over symmetry rotations
    S of max over points of the pixel distance between ``K T_est p`` and ``K T_true S p``.

    Both poses are in the camera frame of ``K``. The distance is in that image's pixels;
    BOP scales it by 640 / image width before its thresholds (:func:`bop_recalls`).
    """
    uv_est = project_cam(K, transform_points(T_cam_est, pts))
    best = np.inf
    for a in np.linspace(0, 2 * np.pi, n_sym, endpoint=False):
        c, s = np.cos(a), np.sin(a)
        S = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
        uv_true = project_cam(K, pts @ (T_cam_true[:3, :3] @ S).T + T_cam_true[:3, 3])
        d = np.linalg.norm(uv_est - uv_true, axis=1)
        best = min(best, float(np.max(d)) if np.isfinite(d).all() else np.inf)
    return best


def model_diameter_m(pts: np.ndarray) -> float:
    """Largest distance between two model points (BOP's object diameter)."""
    from scipy.spatial.distance import pdist

    return float(pdist(np.asarray(pts, float)).max())


ADD_S_THRESHOLD = 0.1
"""ADD-S counts a pose correct under this fraction of the diameter (Hinterstoisser's 0.1 d)."""
MSSD_THRESHOLDS = tuple(np.round(np.arange(0.05, 0.51, 0.05), 2).tolist())
"""BOP 2019's MSSD thresholds, fractions of the object diameter."""
MSPD_THRESHOLDS_PX = tuple(float(t) for t in range(5, 51, 5))
"""BOP 2019's MSPD thresholds in pixels of a 640-px-wide image."""


def pose_errors(T_est: np.ndarray, T_true: np.ndarray, pts: np.ndarray, *,
                K: np.ndarray | None = None, image_width: int | None = None,
                diameter_m: float | None = None) -> dict[str, float]:
    """position_error_mm, axis_error_deg, flipped, add_s_mm, mssd_mm; with ``K`` (both
    poses then in its camera's frame) also mspd_px; with ``image_width`` mspd_640px (BOP's
    width-normalised MSPD); with ``diameter_m`` add_s_d and mssd_d (fractions of it)."""
    out = {
        "position_error_mm": float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]) * 1000),
        "axis_error_deg": axis_angle_deg(T_est[:3, 2], T_true[:3, 2]),
        "flipped": is_flipped(T_est[:3, 2], T_true[:3, 2]),
        "add_s_mm": add_s_m(T_est, T_true, pts) * 1000,
        "mssd_mm": mssd_m(T_est, T_true, pts) * 1000,
    }
    if K is not None:
        out["mspd_px"] = mspd_px(T_est, T_true, pts, K)
        if image_width:
            out["mspd_640px"] = out["mspd_px"] * 640.0 / image_width
    if diameter_m:
        out["add_s_d"] = out["add_s_mm"] / 1000 / diameter_m
        out["mssd_d"] = out["mssd_mm"] / 1000 / diameter_m
    return out


def bop_recalls(errors: list[dict | None]) -> dict[str, float | None]:
    """BOP-style recalls over targets, each a :func:`pose_errors` dict (with ``K``,
    ``image_width`` and ``diameter_m``) or None when it got no pose (a miss).

    ``add_s_recall``: share with ADD-S under :data:`ADD_S_THRESHOLD` d; ``ar_mssd`` and
    ``ar_mspd``: BOP's average recalls over :data:`MSSD_THRESHOLDS` and
    :data:`MSPD_THRESHOLDS_PX`; ``ar``: their mean (BOP's AR also averages VSD, which
    needs a depth renderer of the model and is not computed here).
    """
    n = len(errors)
    if n == 0:
        return {"add_s_recall": None, "ar_mssd": None, "ar_mspd": None, "ar": None}

    def values(key: str) -> np.ndarray:
        return np.array([np.inf if e is None or e.get(key) is None else e[key]
                         for e in errors], float)

    add_s, mssd, mspd = values("add_s_d"), values("mssd_d"), values("mspd_640px")
    ar_mssd = float(np.mean([np.mean(mssd < t) for t in MSSD_THRESHOLDS]))
    ar_mspd = float(np.mean([np.mean(mspd < t) for t in MSPD_THRESHOLDS_PX]))
    return {"add_s_recall": round(float(np.mean(add_s < ADD_S_THRESHOLD)), 4),
            "ar_mssd": round(ar_mssd, 4), "ar_mspd": round(ar_mspd, 4),
            "ar": round((ar_mssd + ar_mspd) / 2, 4)}


def recall_curves(errors: list[dict | None]) -> dict[str, list[float]]:
    """Recall at each of BOP's MSSD and MSPD thresholds (for a figure)."""
    def curve(key: str, ths) -> list[float]:
        v = np.array([np.inf if e is None or e.get(key) is None else e[key] for e in errors])
        return [round(float(np.mean(v < t)), 4) if len(v) else 0.0 for t in ths]

    return {"mssd": curve("mssd_d", MSSD_THRESHOLDS),
            "mspd": curve("mspd_640px", MSPD_THRESHOLDS_PX)}


__all__ = ["PNP_SOLVERS", "PoseEstimate", "solve_pnp", "solve_stereo", "triangulate",
           "pose_errors", "mspd_px", "bop_recalls"]
