"""Plant / background masks (SPEC §2 and §5).

* Near-infrared: vegetation is bright at 800 nm and soil dark, so the histogram of the band
  is bimodal; the threshold is the first local minimum of the (smoothed) histogram inside a
  search window given in 8-bit units (thesis: 20–60 on 8-bit images).
* RGB: Excess Red ``ExR = 1.4 r - g`` on chromatic coordinates (r = R / (R + G + B));
  plant pixels have ``ExR < 0.05`` (thesis Fig. 12).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d


@dataclass(frozen=True)
class Threshold:
    """A histogram threshold and how it was found.

    Attributes
    ----------
    value : float
        Threshold in the image's own units (DN).
    method : str
        ``"first_minimum"`` or ``"otsu_fallback"`` (no minimum in the search window).
    """

    value: float
    method: str


def first_histogram_minimum(
    image: np.ndarray,
    full_scale: float,
    search_range_8bit: tuple[float, float] = (20.0, 60.0),
    bins: int = 256,
    smoothing_bins: float = 2.0,
    mask: np.ndarray | None = None,
) -> Threshold:
    """Threshold at the first local minimum of an image histogram inside a search window.

    Parameters
    ----------
    image
        2-D array of digital numbers (any dtype).
    full_scale
        Largest possible value of the image (e.g. ``2**bit_depth - 1``); the histogram spans
        ``[0, full_scale]``.
    search_range_8bit
        Window (low, high) in 8-bit units where the minimum is searched; scaled by
        ``full_scale / 255``.
    bins
        Number of histogram bins over full scale.
    smoothing_bins
        Standard deviation of the Gaussian smoothing of the histogram (bins); 0 = none.
    mask
        Optional boolean mask of pixels to use.

    Returns
    -------
    Threshold
        The threshold in DN. When the window holds no local minimum, Otsu's threshold is
        returned with ``method="otsu_fallback"``.
    """
    values = np.asarray(image, dtype=np.float64)
    if mask is not None:
        values = values[mask]
    values = values[np.isfinite(values)].ravel()
    if values.size == 0:
        raise ValueError("no finite pixel to threshold")
    hist, edges = np.histogram(values, bins=bins, range=(0.0, float(full_scale)))
    smooth = gaussian_filter1d(hist.astype(float), smoothing_bins) if smoothing_bins > 0 else hist
    centres = 0.5 * (edges[:-1] + edges[1:])
    scale = full_scale / 255.0
    lo, hi = search_range_8bit[0] * scale, search_range_8bit[1] * scale
    inner = np.arange(1, bins - 1)
    is_min = (smooth[inner] < smooth[inner - 1]) & (smooth[inner] <= smooth[inner + 1])
    in_window = (centres[inner] >= lo) & (centres[inner] <= hi)
    candidates = inner[is_min & in_window]
    if candidates.size:
        return Threshold(float(centres[candidates[0]]), "first_minimum")
    from skimage.filters import threshold_otsu

    return Threshold(float(threshold_otsu(values)), "otsu_fallback")


def nir_plant_mask(
    nir: np.ndarray,
    full_scale: float,
    search_range_8bit: tuple[float, float] = (20.0, 60.0),
    bins: int = 256,
    smoothing_bins: float = 2.0,
) -> tuple[np.ndarray, Threshold]:
    """Plant mask from the 800-nm band: pixels brighter than the first histogram minimum.

    Parameters
    ----------
    nir
        800-nm image (DN or BRF scaled to ``full_scale``).
    full_scale, search_range_8bit, bins, smoothing_bins
        See :func:`first_histogram_minimum`.

    Returns
    -------
    mask : numpy.ndarray
        Boolean plant mask, same shape as ``nir``.
    threshold : Threshold
        The threshold used.
    """
    t = first_histogram_minimum(nir, full_scale, search_range_8bit, bins, smoothing_bins)
    return np.asarray(nir) > t.value, t


def excess_red(rgb: np.ndarray) -> np.ndarray:
    """Excess Red index ``1.4 r - g`` on chromatic coordinates.

    Parameters
    ----------
    rgb
        H x W x 3 image (R, G, B order), any numeric dtype.

    Returns
    -------
    numpy.ndarray
        float32 H x W; NaN where R + G + B == 0.
    """
    x = np.asarray(rgb, dtype=np.float32)
    total = x.sum(axis=2)
    with np.errstate(invalid="ignore", divide="ignore"):
        r = x[..., 0] / total
        g = x[..., 1] / total
    exr = 1.4 * r - g
    exr[total <= 0] = np.nan
    return exr


def exr_plant_mask(rgb: np.ndarray, threshold: float = 0.05) -> np.ndarray:
    """Plant mask from an RGB image: ``ExR < threshold`` (SPEC §2).

    Parameters
    ----------
    rgb
        H x W x 3 image (R, G, B).
    threshold
        Excess Red threshold (dimensionless).

    Returns
    -------
    numpy.ndarray
        Boolean plant mask (black pixels are background).
    """
    exr = excess_red(rgb)
    return np.nan_to_num(exr, nan=np.inf) < threshold
