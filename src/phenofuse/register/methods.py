"""Global refinements of the DDTM: feature matching, phase correlation (DFT) and ECC.

Every refinement works between the master and the slave **pre-warped into the master frame
by the DDTM** at the canopy distance, and returns the total slave -> master homography
(refinement composed with the DDTM), so that the slave is resampled once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from phenofuse.params.registration import DftParams, EccParams, FeatureParams
from phenofuse.register.transform import (
    MethodUnavailableError,
    RegistrationError,
    Transform,
    grey,
    normalise,
    warp_image,
)


@dataclass
class MethodOutput:
    """What a registration method returns.

    Attributes
    ----------
    transform : Transform
        Total slave -> master transform.
    metrics : dict[str, float]
        Method-specific diagnostics (matches, inliers, correlation, ...).
    occluded : numpy.ndarray or None
        Boolean master-frame mask of pixels the slave cannot see (depth method only).
    """

    transform: Transform
    metrics: dict[str, float] = field(default_factory=dict)
    occluded: np.ndarray | None = None


def prewarp(slave: np.ndarray, H_ddtm: np.ndarray, master_shape: tuple[int, int]) -> np.ndarray:
    """Grey slave resampled into the master frame by the DDTM (float32, NaN outside)."""
    return warp_image(grey(slave), Transform.homography(H_ddtm, master_shape))


def _to_uint8(image: np.ndarray, valid: np.ndarray) -> np.ndarray:
    return (np.clip(normalise(image, valid), 0.0, 1.0) * 255.0).astype(np.uint8)


# --------------------------------------------------------------------------------------
# Feature matching
# --------------------------------------------------------------------------------------


def feature_availability() -> dict[str, str | None]:
    """Which feature detectors this OpenCV build offers.

    Returns
    -------
    dict[str, str or None]
        ``None`` for an available method, else the reason it is unavailable.
    """
    out: dict[str, str | None] = {}
    for name in ("sift", "surf", "orb", "akaze"):
        try:
            _detector(name, 100)
            out[name] = None
        except MethodUnavailableError as exc:
            out[name] = str(exc)
    return out


def _detector(method: str, max_features: int):
    xf = getattr(cv2, "xfeatures2d", None)
    try:
        if method == "sift":
            return cv2.SIFT_create(nfeatures=max_features), cv2.NORM_L2
        if method == "orb":
            return cv2.ORB_create(nfeatures=max_features), cv2.NORM_HAMMING
        if method == "akaze":
            # OpenCV 5 moved A-KAZE to the contrib module xfeatures2d.
            create = getattr(xf, "AKAZE_create", None) or getattr(cv2, "AKAZE_create", None)
            if create is None:
                raise MethodUnavailableError("A-KAZE is not in this OpenCV build")
            return create(), cv2.NORM_HAMMING
        if method == "surf":
            create = getattr(xf, "SURF_create", None)
            if create is None:
                raise MethodUnavailableError("SURF needs opencv-contrib (xfeatures2d)")
            return create(), cv2.NORM_L2
    except cv2.error as exc:
        msg = str(exc).strip().splitlines()[-1] if str(exc).strip() else repr(exc)
        raise MethodUnavailableError(
            f"{method.upper()} unavailable in OpenCV {cv2.__version__}: {msg}"
        ) from exc
    raise ValueError(f"unknown feature method {method!r}")


_ROBUST = {"usac_magsac": "USAC_MAGSAC", "usac_default": "USAC_DEFAULT", "ransac": "RANSAC"}


def register_features(
    master: np.ndarray,
    slave: np.ndarray,
    H_ddtm: np.ndarray,
    method: str,
    params: FeatureParams | None = None,
    camera: str | None = None,
) -> MethodOutput:
    """Feature-based refinement (SIFT, SURF, ORB or A-KAZE) of the DDTM.

    Key points are detected in the master and in the DDTM-pre-warped slave, matched
    (brute force, cross-check), sorted by descriptor distance; the best ``match_fraction``
    are kept and a robust homography (USAC/RANSAC) is fitted.

    Parameters
    ----------
    master
        Master image, H x W.
    slave
        Slave image (any size, H_s x W_s (x C)).
    H_ddtm
        DDTM homography slave -> master at the canopy distance.
    method
        ``"sift"``, ``"surf"``, ``"orb"`` or ``"akaze"``.
    params
        Feature parameters.
    camera
        Slave name, to pick a per-camera match fraction.

    Returns
    -------
    MethodOutput
        Total homography; metrics ``keypoints_master``, ``keypoints_slave``, ``matches``,
        ``kept``, ``inliers``, ``inlier_ratio``.

    Raises
    ------
    MethodUnavailableError
        The detector is not in this OpenCV build (SURF without non-free).
    RegistrationError
        Too few key points, matches or inliers.
    """
    p = params or FeatureParams()
    det, norm = _detector(method, p.max_features)
    shape = master.shape[:2]
    pw = prewarp(slave, H_ddtm, shape)
    valid_s = np.isfinite(pw)
    m8 = _to_uint8(master, np.isfinite(grey(master)))
    s8 = _to_uint8(pw, valid_s)
    mask_s = cv2.erode(valid_s.astype(np.uint8) * 255, np.ones((9, 9), np.uint8))
    kp_m, des_m = det.detectAndCompute(m8, None)
    kp_s, des_s = det.detectAndCompute(s8, mask_s)
    metrics = {"keypoints_master": float(len(kp_m)), "keypoints_slave": float(len(kp_s))}
    if des_m is None or des_s is None or len(kp_m) < p.min_matches or len(kp_s) < p.min_matches:
        raise RegistrationError(f"{method}: too few key points ({len(kp_m)} / {len(kp_s)})")
    matches = sorted(
        cv2.BFMatcher(norm, crossCheck=True).match(des_s, des_m), key=lambda m: m.distance
    )
    fraction = p.match_fraction_per_camera.get(camera or "", {}).get(method)
    fraction = p.match_fraction.get(method, 0.5) if fraction is None else fraction
    keep = max(p.min_matches, int(math.ceil(fraction * len(matches))))
    kept = matches[:keep]
    metrics.update(matches=float(len(matches)), kept=float(len(kept)))
    if len(kept) < p.min_matches:
        raise RegistrationError(f"{method}: only {len(kept)} matches")
    src = np.float32([kp_s[m.queryIdx].pt for m in kept])
    dst = np.float32([kp_m[m.trainIdx].pt for m in kept])
    G, inl = cv2.findHomography(
        src,
        dst,
        getattr(cv2, _ROBUST[p.robust_method]),
        p.reprojection_threshold_px,
        maxIters=p.max_iterations,
        confidence=p.confidence,
    )
    if G is None or inl is None:
        raise RegistrationError(f"{method}: no homography found")
    n_inl = int(inl.sum())
    metrics.update(inliers=float(n_inl), inlier_ratio=n_inl / len(kept))
    if n_inl < p.min_inliers:
        raise RegistrationError(f"{method}: only {n_inl} inliers (< {p.min_inliers})")
    return MethodOutput(Transform.homography(G @ H_ddtm, shape), metrics)


# --------------------------------------------------------------------------------------
# DFT phase correlation (imreg_dft)
# --------------------------------------------------------------------------------------


def register_dft(
    master: np.ndarray,
    slave: np.ndarray,
    H_ddtm: np.ndarray,
    params: DftParams | None = None,
) -> MethodOutput:
    """Fourier phase correlation (similarity: scale, rotation, translation) after DDTM.

    Uses :func:`imreg_dft.similarity` (Reddy & Chatterji 1996) on the master and the
    pre-warped slave, downsampled by ``params.downscale``, with the search constrained
    around the identity (the DDTM already holds the bulk of the transform).

    Returns
    -------
    MethodOutput
        Total homography; metrics ``scale``, ``angle_deg``, ``tx_px``, ``ty_px``, ``success``.
    """
    import imreg_dft

    p = params or DftParams()
    shape = master.shape[:2]
    pw = prewarp(slave, H_ddtm, shape)
    valid = np.isfinite(pw)
    m = normalise(master)
    s = normalise(pw, valid)
    s[~valid] = float(np.median(s[valid])) if np.any(valid) else 0.0
    k = p.downscale
    if k > 1:
        size = (shape[1] // k, shape[0] // k)
        m = cv2.resize(m, size, interpolation=cv2.INTER_AREA)
        s = cv2.resize(s, size, interpolation=cv2.INTER_AREA)
    constraints = {"scale": [1.0, p.max_scale_change / 2], "angle": [0.0, p.max_rotation_deg / 2]}
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = imreg_dft.similarity(m, s, numiter=p.iterations, order=1, constraints=constraints)
    scale, angle = float(res["scale"]), float(res["angle"])
    ty, tx = (float(v) * k for v in res["tvec"])
    h, w = shape
    c = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    a = math.radians(-angle)
    A = scale * np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    M = np.eye(3)
    M[:2, :2] = A
    M[:2, 2] = c + np.array([tx, ty]) - A @ c
    metrics = {
        "scale": scale,
        "angle_deg": angle,
        "tx_px": tx,
        "ty_px": ty,
        "success": float(res.get("success", np.nan)),
    }
    if not np.all(np.isfinite(M)):
        raise RegistrationError("dft: non-finite similarity")
    return MethodOutput(Transform.homography(M @ H_ddtm, shape), metrics)


# --------------------------------------------------------------------------------------
# ECC
# --------------------------------------------------------------------------------------

_MOTION = {
    "translation": cv2.MOTION_TRANSLATION,
    "euclidean": cv2.MOTION_EUCLIDEAN,
    "affine": cv2.MOTION_AFFINE,
    "homography": cv2.MOTION_HOMOGRAPHY,
}


def _ecc_input(image: np.ndarray, valid: np.ndarray, kind: str) -> np.ndarray:
    x = normalise(image, valid)
    if kind == "gradient":
        x = cv2.GaussianBlur(x, (0, 0), 1.0)
        gx = cv2.Sobel(x, cv2.CV_32F, 1, 0, ksize=3)
        gy = cv2.Sobel(x, cv2.CV_32F, 0, 1, ksize=3)
        x = cv2.magnitude(gx, gy)
        x[~valid] = 0.0
    return x


def ecc_warp(
    template: np.ndarray,
    image: np.ndarray,
    image_valid: np.ndarray,
    params: EccParams | None = None,
    motion: str | None = None,
) -> tuple[np.ndarray, float]:
    """Coarse-to-fine ECC between two images of the same frame.

    Parameters
    ----------
    template
        Reference image (master), H x W.
    image
        Image to align (pre-warped slave), H x W; NaN or ``~image_valid`` = no value.
    image_valid
        Boolean mask of valid ``image`` pixels.
    params
        ECC parameters.
    motion
        Override of ``params.motion``.

    Returns
    -------
    warp : numpy.ndarray
        3 x 3 matrix mapping template pixels to ``image`` pixels.
    correlation : float
        Final enhanced correlation coefficient (finest level).

    Raises
    ------
    RegistrationError
        ECC did not converge (OpenCV error) or produced a non-finite warp.
    """
    p = params or EccParams()
    mt = _MOTION[motion or p.motion]
    valid_t = np.isfinite(grey(template))
    kind = "intensity" if p.input == "signed_intensity" else p.input
    t = _ecc_input(template, valid_t, kind)
    s = _ecc_input(image, image_valid, kind)
    if p.input == "signed_intensity":
        both = valid_t & image_valid
        if np.any(both) and np.corrcoef(t[both], s[both])[0, 1] < 0:
            # contrast inversion between bands (plants dark at 490 nm, bright at 800 nm)
            s = np.where(image_valid, 1.0 - s, 0.0).astype(np.float32)
    W = np.eye(3, dtype=np.float32)
    cc = float("nan")
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, p.iterations, p.epsilon)
    for level in range(p.pyramid_levels - 1, -1, -1):
        f = 2.0**-level
        if level:
            size = (max(8, int(t.shape[1] * f)), max(8, int(t.shape[0] * f)))
            tl = cv2.resize(t, size, interpolation=cv2.INTER_AREA)
            sl = cv2.resize(s, size, interpolation=cv2.INTER_AREA)
            ml = cv2.resize(valid_t.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST)
            vl = cv2.resize(image_valid.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST)
        else:
            tl, sl, ml, vl = t, s, valid_t.astype(np.uint8), image_valid.astype(np.uint8)
        S = np.diag([f, f, 1.0]).astype(np.float32)
        Wl = (S @ W @ np.linalg.inv(S)).astype(np.float32)
        if mt != cv2.MOTION_HOMOGRAPHY:
            Wl = Wl[:2].copy()
        try:
            cc, Wl = cv2.findTransformECCWithMask(tl, sl, ml, vl, Wl, mt, crit, p.gauss_filter_size)
        except cv2.error as exc:
            raise RegistrationError(
                f"ecc did not converge at pyramid level {level}: {exc}"
            ) from exc
        if Wl.shape[0] == 2:
            Wl = np.vstack([Wl, [0, 0, 1]]).astype(np.float32)
        W = (np.linalg.inv(S) @ Wl @ S).astype(np.float32)
    if not np.all(np.isfinite(W)):
        raise RegistrationError("ecc: non-finite warp")
    return W.astype(float), float(cc)


def register_ecc(
    master: np.ndarray,
    slave: np.ndarray,
    H_ddtm: np.ndarray,
    params: EccParams | None = None,
) -> MethodOutput:
    """ECC refinement of the DDTM (OpenCV ``findTransformECC``, image pyramid).

    Returns
    -------
    MethodOutput
        Total homography; metric ``correlation`` (final ECC coefficient).

    Raises
    ------
    RegistrationError
        No convergence, or correlation below ``params.min_correlation``.
    """
    p = params or EccParams()
    shape = master.shape[:2]
    pw = prewarp(slave, H_ddtm, shape)
    valid = np.isfinite(pw)
    W, cc = ecc_warp(master, pw, valid, p)
    if cc < p.min_correlation:
        raise RegistrationError(f"ecc: correlation {cc:.3f} < {p.min_correlation}")
    # W maps master px -> pre-warped px; pre-warped = master frame of the DDTM.
    H = np.linalg.inv(W) @ H_ddtm
    return MethodOutput(Transform.homography(H, shape), {"correlation": cc})
