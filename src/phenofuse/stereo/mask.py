"""RGB plant mask of the stereo stage: Excess Red with an adaptive threshold.

The thesis thresholds ExR = 1.4 r - g at 0.05 on *relative reflectance* (SPEC §2). The
stereo stage receives raw digital numbers, whose channels carry unequal band irradiances
and gains (the green channel of a daylight RGB camera collects ~20-40 % more than red):
chromatic coordinates then shift, and soil (ExR ~0.08-0.2 in reflectance) falls to
~0.01, below 0.05, so most soil is taken for plant. The histogram of ExR stays bimodal
(plants low, soil high) whatever the gains, so the threshold is Otsu's when the histogram
has a clear valley there (two modes), and the fixed threshold otherwise (e.g. a full
canopy with no soil in view).
"""

from __future__ import annotations

import numpy as np

from phenofuse.segment.plant import excess_red


def otsu_valley(values: np.ndarray, bins: int = 128) -> tuple[float, float]:
    """Otsu's threshold of a sample and the depth of the histogram's valley there.

    Returns
    -------
    threshold : float
        Value maximising the between-class variance.
    valley_ratio : float
        Smoothed histogram at the threshold divided by the lower of the two classes'
        highest bins: ~1 for a unimodal sample (Otsu splits any sample, even a Gaussian),
        near 0 for two well separated modes.
    """
    from scipy.ndimage import gaussian_filter1d

    v = np.asarray(values, np.float64)
    v = v[np.isfinite(v)]
    if v.size < 2 or v.max() <= v.min():
        return float("nan"), 1.0
    hist, edges = np.histogram(v, bins=bins)
    p = hist / hist.sum()
    centres = 0.5 * (edges[:-1] + edges[1:])
    w0 = np.cumsum(p)
    m0 = np.cumsum(p * centres)
    mt = m0[-1]
    w1 = 1.0 - w0
    with np.errstate(invalid="ignore", divide="ignore"):
        between = (mt * w0 - m0) ** 2 / (w0 * w1)
    between[~np.isfinite(between)] = 0.0
    k = int(np.argmax(between[:-1]))
    h = gaussian_filter1d(hist.astype(float), 1.5)
    low, high = h[: k + 1].max(), h[k + 1 :].max()
    valley = h[k : k + 2].min()
    ratio = float(valley / min(low, high)) if min(low, high) > 0 else 1.0
    return float(edges[k + 1]), ratio


def adaptive_exr_mask(
    rgb: np.ndarray,
    threshold: float = 0.05,
    adaptive: bool = True,
    max_valley_ratio: float = 0.7,
) -> tuple[np.ndarray, float, str]:
    """Plant mask ``ExR < t`` of an RGB image, ``t`` adaptive (Otsu) or fixed.

    Parameters
    ----------
    rgb
        ``H x W x 3`` image (R, G, B), digital numbers or reflectance.
    threshold
        Fixed threshold (thesis 0.05 on relative reflectance).
    adaptive
        Use Otsu's threshold of the ExR histogram when the histogram has a valley there
        no higher than ``max_valley_ratio`` of its lower mode (:func:`otsu_valley`).
    max_valley_ratio
        See above (0-1).

    Returns
    -------
    mask : numpy.ndarray
        Boolean ``H x W`` plant mask (black pixels are background).
    threshold : float
        Threshold used.
    method : str
        ``"otsu"`` or ``"fixed"``.
    """
    exr = excess_red(rgb)
    t, method = float(threshold), "fixed"
    if adaptive:
        step = max(1, int(np.sqrt(exr.size / 250_000)))
        sample = exr[::step, ::step]
        sample = sample[np.isfinite(sample) & (np.abs(sample) < 1.5)]
        otsu, valley = otsu_valley(sample)
        if np.isfinite(otsu) and valley <= max_valley_ratio:
            t, method = otsu, "otsu"
    return np.nan_to_num(exr, nan=np.inf) < t, t, method
