"""Disparity of a rectified pair: 8-bit conversion, SGBM, range widening, gap filling.

* Input deeper than 8 bits (OpenCV SGBM only matches 8-bit images) is converted with a
  *contrast-preserving* stretch: by default the square root of the grey level (``tone =
  "sqrt"``) is stretched linearly so that the ``contrast_low_pct`` and
  ``contrast_high_pct`` percentiles of the two images together map to 0 and 255, and the
  same mapping is applied to both views. A plain bit shift (``x >> 4`` for 12-bit) would
  keep an under-exposed canopy in a few dozen grey levels; the stretch spreads the levels
  actually used over the full 8-bit range, and one mapping for both views keeps the
  photometric consistency the matcher relies on. The square root equalises shot noise
  (Anscombe) and gives shaded leaves and soil, a tenth as bright as sunlit leaves under a
  clear sky, three times more grey levels than a linear stretch.
* SGBM (Hirschmüller 2008, ``cv2.StereoSGBM``) with the left-right consistency check
  (``disp12MaxDiff``), speckle removal and the uniqueness test. The pair is padded with
  ``min_disparity + num_disparities`` black columns before matching (SGBM leaves that many
  columns on the left of its input unmatched), so every left pixel whose match lies in the
  right image gets a disparity; the range is clamped to the image width (a range wider than
  the image makes OpenCV fail with an "insufficient memory" error).
* The disparity range is widened and matching repeated while the histogram of valid
  disparities piles up at its upper limit (thesis Ch. IV §3.2).
* Gaps are filled by the WLS filter (``cv2.ximgproc``, Min et al. 2014), by Yun's
  neighbourhood interpolation (a gap pixel is filled with the mean of the valid pixels of
  its neighbourhood only when enough of them are valid; repeated a few passes) or left empty.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from phenofuse.params.stereo import StereoParams
from phenofuse.stereo.errors import StereoInputError

_MODES = {
    "sgbm": cv2.STEREO_SGBM_MODE_SGBM,
    "hh": cv2.STEREO_SGBM_MODE_HH,
    "sgbm_3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    "hh4": cv2.STEREO_SGBM_MODE_HH4,
}


@dataclass(frozen=True)
class DisparityResult:
    """Disparity of a rectified pair.

    Attributes
    ----------
    disparity : numpy.ndarray
        float32 ``H x W`` disparity of the left view (px of the matching grid); NaN = none.
        A left pixel (x, y) matches the right pixel (x - d, y).
    raw : numpy.ndarray
        float32 ``H x W`` SGBM disparity before gap filling (NaN = no match).
    min_disparity, num_disparities : int
        Search range finally used (after widening).
    widened : int
        Number of widenings performed.
    block_size : int
        SGBM block size used (px).
    fill : str
        Gap-filling mode applied.
    requested_num_disparities : int or None
        Range asked for; larger than the initial range used when it was clamped to the
        image width.
    """

    disparity: np.ndarray
    raw: np.ndarray
    min_disparity: int
    num_disparities: int
    widened: int
    block_size: int
    fill: str
    requested_num_disparities: int | None = None

    @property
    def clamped(self) -> bool:
        """The requested range was wider than the image and was clamped."""
        return (
            self.requested_num_disparities is not None
            and self.widened == 0
            and self.num_disparities < self.requested_num_disparities
        )

    @property
    def raw_valid_fraction(self) -> float:
        """Share of pixels with a raw SGBM match."""
        return float(np.isfinite(self.raw).mean())

    @property
    def valid_fraction(self) -> float:
        """Share of pixels with a disparity after filling."""
        return float(np.isfinite(self.disparity).mean())


def infer_bit_depth(image: np.ndarray) -> int:
    """Bit depth implied by an image's dtype (uint8 -> 8, other integers -> their size,
    float -> 16)."""
    dtype = np.asarray(image).dtype
    if dtype == np.uint8 or dtype == np.bool_:
        return 8
    if np.issubdtype(dtype, np.integer):
        return 8 * dtype.itemsize
    return 16


def to_grey(image: np.ndarray) -> np.ndarray:
    """Grey image (``H x W``, float32) from an ``H x W`` or ``H x W x 3`` (R, G, B) image."""
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    if img.ndim == 2:
        return img.astype(np.float32, copy=False)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        return cv2.cvtColor(img[..., :3].astype(np.float32), cv2.COLOR_RGB2GRAY)
    raise StereoInputError("bad_shape", f"expected H x W or H x W x 3 image, got {img.shape}")


def to_8bit_pair(
    left: np.ndarray,
    right: np.ndarray,
    bit_depth: int | None = None,
    low_pct: float = 0.5,
    high_pct: float = 99.5,
    tone: str = "sqrt",
) -> tuple[np.ndarray, np.ndarray]:
    """Convert a grey (or RGB) pair to 8-bit grey images for matching.

    8-bit input is converted to grey only. Deeper input is passed through the tone curve
    (``"sqrt"`` or ``"linear"``) and stretched linearly so that the ``low_pct`` and
    ``high_pct`` percentiles of both images together map to 0 and 255 (one mapping for
    both views; see the module docstring).

    Parameters
    ----------
    left, right
        Images ``H x W`` or ``H x W x 3`` (R, G, B), integer or float digital numbers.
    bit_depth
        Bits per sample; None = from the dtype.
    low_pct, high_pct
        Percentiles (%) mapped to 0 and 255 for > 8-bit input.
    tone
        Tone curve applied to > 8-bit input before the stretch: ``"sqrt"`` (square root,
        equalises shot noise) or ``"linear"``.

    Returns
    -------
    tuple of numpy.ndarray
        uint8 ``H x W`` left and right images.

    Raises
    ------
    StereoInputError
        ``blank_image`` when an image holds a single value (all black, lens cap).
    """
    depth = infer_bit_depth(left) if bit_depth is None else bit_depth
    la, ra = np.asarray(left), np.asarray(right)
    if tone not in ("sqrt", "linear"):
        raise ValueError(f"tone must be 'sqrt' or 'linear', got {tone!r}")
    if la.dtype == np.uint16 and ra.dtype == np.uint16:
        return _uint16_to_8bit(la, ra, low_pct, high_pct, tone)
    gl, gr = to_grey(left), to_grey(right)
    for name, g in (("left", gl), ("right", gr)):
        if not np.isfinite(g).any() or float(np.nanmax(g)) <= float(np.nanmin(g)):
            raise StereoInputError("blank_image", f"the {name} image holds a single value")
    if depth <= 8 and np.asarray(left).dtype == np.uint8 and np.asarray(right).dtype == np.uint8:
        return (
            np.clip(np.rint(gl), 0, 255).astype(np.uint8),
            np.clip(np.rint(gr), 0, 255).astype(np.uint8),
        )
    if tone == "sqrt":
        gl, gr = np.sqrt(np.maximum(gl, 0.0)), np.sqrt(np.maximum(gr, 0.0))
    step = max(1, int(np.sqrt(gl.size / 250_000)))
    sample = np.concatenate([gl[::step, ::step].ravel(), gr[::step, ::step].ravel()])
    lo, hi = np.nanpercentile(sample, [low_pct, high_pct])
    if hi <= lo:
        lo, hi = float(np.nanmin(sample)), float(np.nanmax(sample))
    scale = 255.0 / (hi - lo)
    out = []
    for g in (gl, gr):
        v = np.nan_to_num((g - lo) * scale, nan=0.0)
        out.append(np.clip(np.rint(v), 0, 255).astype(np.uint8))
    return out[0], out[1]


def _grey16(img: np.ndarray, name: str) -> np.ndarray:
    if img.ndim == 3 and img.shape[2] >= 3:
        return cv2.cvtColor(np.ascontiguousarray(img[..., :3]), cv2.COLOR_RGB2GRAY)
    if img.ndim == 3 and img.shape[2] == 1:
        return img[..., 0]
    if img.ndim == 2:
        return img
    raise StereoInputError("bad_shape", f"the {name} image has shape {img.shape}")


def _uint16_to_8bit(
    left: np.ndarray, right: np.ndarray, low_pct: float, high_pct: float, tone: str = "sqrt"
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`to_8bit_pair` for uint16 input through a 65536-entry look-up table."""
    gl, gr = _grey16(left, "left"), _grey16(right, "right")
    for name, g in (("left", gl), ("right", gr)):
        if int(g.max()) <= int(g.min()):
            raise StereoInputError("blank_image", f"the {name} image holds a single value")
    step = max(1, int(np.sqrt(gl.size / 250_000)))
    sample = np.concatenate([gl[::step, ::step].ravel(), gr[::step, ::step].ravel()])
    levels = np.arange(65536, dtype=np.float64)
    if tone == "sqrt":
        levels = np.sqrt(levels)
    sample = levels[sample]
    lo, hi = np.percentile(sample, [low_pct, high_pct])
    if hi <= lo:
        lo, hi = float(sample.min()), float(sample.max())
    lut = np.clip(np.rint((levels - lo) * 255.0 / (hi - lo)), 0, 255).astype(np.uint8)
    return lut[gl], lut[gr]


def bin_image(image: np.ndarray, factor: int) -> np.ndarray:
    """Average over ``factor x factor`` squares (``cv2.INTER_AREA``); 1 returns the image.

    The binned pixel ``j`` covers original pixels ``factor*j .. factor*j + factor - 1``, so
    its centre is at original coordinate ``factor*j + (factor - 1) / 2``.
    """
    if factor == 1:
        return image
    h, w = image.shape[:2]
    h2, w2 = h // factor, w // factor
    return cv2.resize(image[: h2 * factor, : w2 * factor], (w2, h2), interpolation=cv2.INTER_AREA)


def _matcher(params: StereoParams, block: int, min_d: int, num_d: int):
    p1 = params.p1 if params.p1 is not None else 8 * block * block
    p2 = params.p2 if params.p2 is not None else 32 * block * block
    return cv2.StereoSGBM_create(
        minDisparity=int(min_d),
        numDisparities=int(num_d),
        blockSize=int(block),
        P1=int(p1),
        P2=int(max(p2, p1 + 1)),
        disp12MaxDiff=int(params.lr_max_diff),
        preFilterCap=int(params.pre_filter_cap),
        uniquenessRatio=int(params.uniqueness_ratio),
        speckleWindowSize=int(params.speckle_window_size),
        speckleRange=int(params.speckle_range),
        mode=_MODES[params.mode],
    )


def _pad(image: np.ndarray, pad: int, right_side: bool, value: float = 0) -> np.ndarray:
    """``pad`` constant columns on the left (and on the right when ``right_side``)."""
    if pad <= 0:
        return image
    return cv2.copyMakeBorder(
        image, 0, 0, pad, pad if right_side else 0, cv2.BORDER_CONSTANT, value=value
    )


def _padded_compute(
    matcher, first: np.ndarray, second: np.ndarray, pad: int, right_side: bool, swap=False
) -> np.ndarray:
    """``matcher.compute(first, second)`` on padded images.

    SGBM gives no disparity in the ``min_disparity + num_disparities`` first columns of
    its input; black padding columns move that band out of the image. For the left view
    (``swap=False``) the result is cropped back to the image; the right matcher's result
    (``swap=True``) is returned padded, in the padded frame the WLS filter works in.
    """
    pad = max(0, int(pad))
    out = matcher.compute(_pad(first, pad, right_side), _pad(second, pad, right_side))
    if swap:
        return out
    return out[:, pad : pad + first.shape[1]]


def _to_float(raw: np.ndarray, min_d: int) -> np.ndarray:
    d = raw.astype(np.float32) / 16.0
    d[raw < min_d * 16] = np.nan
    return d


def piles_up_at_limit(disparity: np.ndarray, max_disparity: float, fraction: float) -> bool:
    """True when more than ``fraction`` of the valid disparities lie within 2 px of the
    search range's upper limit ``max_disparity`` (px)."""
    d = disparity[np.isfinite(disparity)]
    if d.size == 0:
        return False
    return bool(np.mean(d >= max_disparity - 2.0) > fraction)


def fill_gaps(
    values: np.ndarray,
    window: int,
    min_count: float,
    iterations: int,
    statistic: Literal["mean", "min", "max"] = "mean",
    region: np.ndarray | None = None,
) -> np.ndarray:
    """Neighbourhood gap filling (Yun's method), the one implementation behind
    :func:`yun_fill` (disparity) and :func:`phenofuse.register.depth.fill_depth_holes` (depth).

    A gap pixel (NaN or infinite) is given a value from the valid pixels of its ``window x
    window`` neighbourhood when at least ``min_count`` of them are valid; the pass is repeated
    ``iterations`` times so that filled pixels can support their neighbours, which bounds the
    size of the gaps closed.

    Parameters
    ----------
    values
        ``H x W`` map, NaN = gap.
    window
        Side of the neighbourhood (px).
    min_count
        Number of valid neighbours required.
    iterations
        Most passes.
    statistic
        Value given: ``"mean"`` of the valid neighbours, their ``"min"`` or their ``"max"``
        (the farthest surface is the smallest disparity, the largest depth).
    region
        Optional boolean mask of pixels that may be filled.

    Returns
    -------
    numpy.ndarray
        float32 filled copy.
    """
    d = np.array(values, dtype=np.float32, copy=True)
    kernel = np.ones((window, window), np.uint8)
    for _ in range(iterations):
        valid = np.isfinite(d)
        if valid.all():
            break
        cnt = cv2.boxFilter(
            valid.astype(np.float32), -1, (window, window), normalize=False,
            borderType=cv2.BORDER_CONSTANT,
        )  # fmt: skip
        fill = ~valid & (cnt >= min_count)
        if region is not None:
            fill &= region
        if statistic == "min":
            far = np.where(valid, d, np.float32(np.inf)).astype(np.float32)
            value = cv2.erode(far, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=np.inf)
            fill &= np.isfinite(value)
        elif statistic == "max":
            value = cv2.dilate(np.where(valid, d, -np.inf).astype(np.float32), kernel)
            fill &= np.isfinite(value)
        else:
            tot = cv2.boxFilter(
                np.where(valid, d, 0.0).astype(np.float32), -1, (window, window),
                normalize=False, borderType=cv2.BORDER_CONSTANT,
            )  # fmt: skip
            value = tot / np.maximum(cnt, 1.0)
        if not fill.any():
            break
        d[fill] = value[fill]
    return d


def yun_fill(
    disparity: np.ndarray,
    window: int = 7,
    min_valid: float = 0.5,
    iterations: int = 3,
    region: np.ndarray | None = None,
    statistic: Literal["mean", "background"] = "mean",
) -> np.ndarray:
    """Fill gaps only where the neighbourhood holds enough valid values (Yun's method).

    A gap pixel is given a value from the valid pixels of its ``window x window``
    neighbourhood when at least ``min_valid`` of that neighbourhood is valid; the pass is
    repeated ``iterations`` times so that filled pixels can support their neighbours
    (:func:`fill_gaps`).

    Parameters
    ----------
    disparity
        float32 ``H x W`` map, NaN = gap.
    window
        Side of the neighbourhood (px, odd).
    min_valid
        Share of valid neighbours required (0-1].
    iterations
        Number of passes.
    region
        Optional boolean mask of pixels that may be filled (e.g. the valid rectified zone).
    statistic
        ``"mean"`` of the valid neighbours, or ``"background"``: their smallest disparity
        (the farthest surface). Gaps left by the left-right check are mostly occlusions,
        surfaces hidden from one view behind a nearer one, so they belong to the background
        (SGM fills occlusions the same way, Hirschmüller 2008); the mean carries the nearer
        layer's disparity into them.

    Returns
    -------
    numpy.ndarray
        float32 filled copy.
    """
    window = window if window % 2 == 1 else window + 1
    need = min_valid * window * window - 1e-3
    return fill_gaps(
        disparity, window, need, iterations, "min" if statistic == "background" else "mean", region
    )


def refine_subpixel(
    left: np.ndarray,
    right: np.ndarray,
    disparity: np.ndarray,
    window: int = 7,
    iterations: int = 2,
    max_change: float = 0.5,
) -> np.ndarray:
    """Sub-pixel refinement of a disparity map by local Gauss-Newton (Lucas-Kanade) steps.

    SGBM interpolates the sub-pixel disparity with a parabola through three matching costs,
    which pulls estimates towards integer values ("pixel locking": up to ~0.3 px, i.e.
    ~0.6 % of depth on the thesis pair). Each pass warps the right image by the current
    disparity and moves every pixel's disparity by the step that minimises the zero-mean
    sum of squared differences over a ``window x window`` neighbourhood
    (``delta = -sum(e * g) / sum(g^2)``, ``e`` the residual, ``g`` the warped right
    gradient). Pixels whose refined value leaves ``max_change`` of the SGBM value keep the
    SGBM value.

    Parameters
    ----------
    left, right
        Rectified uint8 (or float) ``H x W`` images.
    disparity
        float32 disparity of the left view (px), NaN = none.
    window
        Side of the summing window (px).
    iterations
        Gauss-Newton passes.
    max_change
        Largest accepted change from the input disparity (px).

    Returns
    -------
    numpy.ndarray
        float32 refined disparity (NaN kept).
    """
    L = np.asarray(left, np.float32)
    R = np.asarray(right, np.float32)
    d0 = np.asarray(disparity, np.float32)
    valid = np.isfinite(d0)
    if not valid.any():
        return d0.copy()
    h, w = L.shape
    k = np.array([[-0.5, 0.0, 0.5]], np.float32)
    Rx = cv2.filter2D(R, -1, k, borderType=cv2.BORDER_REPLICATE)
    xs = np.broadcast_to(np.arange(w, dtype=np.float32)[None, :], (h, w))
    ys = np.broadcast_to(np.arange(h, dtype=np.float32)[:, None], (h, w))
    size = (window, window)

    def mean(a: np.ndarray) -> np.ndarray:
        return cv2.boxFilter(a, -1, size, borderType=cv2.BORDER_REFLECT)

    Lz = L - mean(L)
    d = np.where(valid, d0, 0.0).astype(np.float32)
    for _ in range(iterations):
        mx = xs - d
        Rw = cv2.remap(R, mx, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        Gw = cv2.remap(Rx, mx, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        # zero-mean residual; the gradient's local mean is ~0 and is not removed
        e = Lz - Rw + mean(Rw)
        num = mean(e * Gw)
        den = mean(Gw * Gw)
        np.maximum(den, 1e-3, out=den)
        step = np.clip(-num / den, -0.5, 0.5)
        d += step
    keep = valid & (np.abs(d - d0) <= max_change) & np.isfinite(d)
    out = np.where(keep, d, d0).astype(np.float32)
    out[~valid] = np.nan
    return out


def compute_disparity(
    left: np.ndarray,
    right: np.ndarray,
    params: StereoParams,
    bit_depth: int = 8,
    valid_region: np.ndarray | None = None,
) -> DisparityResult:
    """Disparity of a rectified 8-bit grey pair by SGBM, with range widening and gap filling.

    Parameters
    ----------
    left, right
        Rectified uint8 ``H x W`` images (left is the reference); see :func:`to_8bit_pair`.
    params
        Stereo parameters (block size, penalties, range, filling...).
    bit_depth
        Bit depth of the original data, which selects the block size (8 -> 9 px, more -> 15 px
        by default).
    valid_region
        Optional boolean ``H x W`` mask of pixels that both rectified views cover; outside it
        the disparity is NaN.

    Returns
    -------
    DisparityResult

    Raises
    ------
    StereoInputError
        ``bad_shape``, ``size_mismatch``, ``blank_image``, ``image_too_small`` (the
        matching grid is narrower than a 16-px range or smaller than the block) or
        ``no_matches``.
    """
    left = np.asarray(left)
    right = np.asarray(right)
    if left.ndim != 2 or right.ndim != 2 or left.dtype != np.uint8 or right.dtype != np.uint8:
        raise StereoInputError(
            "bad_shape",
            f"expected two uint8 H x W images, got {left.shape} {left.dtype} and "
            f"{right.shape} {right.dtype}",
        )
    if left.shape != right.shape:
        raise StereoInputError("size_mismatch", f"left {left.shape} vs right {right.shape}")
    if left.max() == left.min() or right.max() == right.min():
        raise StereoInputError("blank_image", "one image of the pair holds a single value")
    block = params.sgbm_block_size(bit_depth)
    min_d = int(params.min_disparity)
    num_d = int(params.num_disparities)
    h, w = left.shape
    if min(h, w) < block or w - min_d < 16:
        raise StereoInputError(
            "image_too_small",
            f"a {w} x {h} px matching grid cannot hold the {block}-px SGBM block and a "
            f"16-px disparity range from {min_d} px (lower the binning)",
        )
    # disparities >= the width match nothing: clamp the range (OpenCV fails otherwise)
    cap = 16 * ((w - min_d) // 16)
    requested = num_d
    num_d = min(num_d, cap)
    widened = 0
    pad_right = params.fill == "wls"
    while True:
        matcher = _matcher(params, block, min_d, num_d)
        raw_left = _padded_compute(matcher, left, right, min_d + num_d, False)
        raw = _to_float(raw_left, min_d)
        if valid_region is not None:
            raw[~valid_region] = np.nan
        if (
            params.auto_widen
            and num_d + params.widen_step <= min(params.max_num_disparities, cap)
            and piles_up_at_limit(raw, min_d + num_d - 1, params.widen_fraction)
        ):
            num_d += params.widen_step
            widened += 1
            continue
        break
    if not np.isfinite(raw).any():
        raise StereoInputError("no_matches", "SGBM found no match between the two images")
    if params.subpixel_refine:
        raw = refine_subpixel(left, right, raw, params.refine_window, params.refine_iterations)
        raw_left = np.where(np.isfinite(raw), np.rint(raw * 16.0), (min_d - 1) * 16).astype(
            np.int16
        )
    if params.fill == "wls":
        pad = min_d + num_d
        right_matcher = cv2.ximgproc.createRightMatcher(matcher)
        raw_right = _padded_compute(right_matcher, right, left, pad, pad_right, swap=True)
        wls = cv2.ximgproc.createDisparityWLSFilter(matcher)
        wls.setLambda(float(params.wls_lambda))
        wls.setSigmaColor(float(params.wls_sigma_color))
        lp, rp = _pad(left, pad, pad_right), _pad(right, pad, pad_right)
        filtered = wls.filter(
            _pad(raw_left, pad, pad_right, (min_d - 1) * 16),
            lp,
            disparity_map_right=raw_right,
            right_view=rp,
        )
        disp = _to_float(filtered[:, pad : pad + w], min_d)
        if valid_region is not None:
            disp[~valid_region] = np.nan
    elif params.fill == "yun":
        disp = yun_fill(
            raw,
            params.yun_window,
            params.yun_min_valid,
            params.yun_iterations,
            valid_region,
            statistic=params.yun_statistic,
        )
    else:
        disp = raw.copy()
    return DisparityResult(
        disparity=disp,
        raw=raw,
        min_disparity=min_d,
        num_disparities=num_d,
        widened=widened,
        block_size=block,
        fill=params.fill,
        requested_num_disparities=requested,
    )


def bad_pixel_rate(
    estimate: np.ndarray,
    truth: np.ndarray,
    threshold: float = 1.0,
    mask: np.ndarray | None = None,
) -> float:
    """Middlebury "bad pixel" percentage: share of evaluated pixels with ``|d - d_gt| > t``.

    Parameters
    ----------
    estimate, truth
        Disparity maps (px); NaN in ``estimate`` counts as bad, pixels where ``truth`` is not
        finite or ``<= 0`` are not evaluated.
    threshold
        Error threshold (px).
    mask
        Optional boolean mask restricting the evaluated pixels (e.g. non-occluded).

    Returns
    -------
    float
        Percentage (0-100).
    """
    gt = np.asarray(truth, dtype=np.float64)
    evaluated = np.isfinite(gt) & (gt > 0)
    if mask is not None:
        evaluated &= mask
    if not evaluated.any():
        raise ValueError("no pixel to evaluate")
    est = np.asarray(estimate, dtype=np.float64)[evaluated]
    err = np.abs(est - gt[evaluated])
    bad = ~np.isfinite(err) | (err > threshold)
    return float(100.0 * bad.mean())
