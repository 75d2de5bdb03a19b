"""3-D descriptors of the canopy from the height map and the 3-D points (docs/methods/stereo.md).

* Height descriptors: median, 75th and 95th percentiles and mean of plant-pixel heights.
* Ear-top height: mean over ear objects of each object's 95th-percentile height.
* Leaf angle: a plane is fitted to the leaf points of a window around each sampled leaf
  pixel; the leaf angle is the zenith angle of the plane's normal, i.e. its angle to the
  vertical. The default fit is least squares of the position along the window's viewing
  ray on the two lateral coordinates (stereo errors lie along the rays); total least squares
  (smallest eigenvector of the 3-D covariance) is kept as an option.
* Plausible height %: share of plant pixels whose height lies between the ground and the
  plausible top (``plausible_min_distance_m`` below the cameras).
* Canopy distance: median depth of the plant pixels.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np

Trait = tuple[float, str]


@dataclass(frozen=True)
class LeafAngles:
    """Leaf zenith angles from local plane fits.

    Attributes
    ----------
    mean_deg : float
        Mean zenith angle of the fitted normals (deg), NaN when no plane could be fitted.
    angles_deg : numpy.ndarray
        Zenith angle of each fitted plane (deg, 0 = horizontal leaf, 90 = vertical).
    bin_edges_deg : numpy.ndarray
        Edges of the distribution's bins (deg, 0-90).
    fractions : numpy.ndarray
        Share of fitted planes in each bin (sums to 1 when any plane was fitted).
    centres : numpy.ndarray
        int ``N x 2`` (row, column) of each fitted window's centre in the grid of the
        points given to :func:`leaf_angles` (same order as ``angles_deg``).
    agreement : float
        Neighbour agreement of the fitted inclinations: for pairs of non-overlapping
        windows of one surface piece, side by side, ``mean(s_i . s_j) / mean(|s|^2)`` with
        ``s = sin(zenith) * (horizontal direction of the normal)``. Independent fit errors
        add to the denominator only, so this estimates the share of the spread of ``s`` that
        is leaf shape rather than noise (1 = smooth leaves, no noise; ~0 = the fitted angles
        are noise). NaN when no pair exists.
    n_pairs : int
        Window pairs behind ``agreement``.
    """

    mean_deg: float
    angles_deg: np.ndarray
    bin_edges_deg: np.ndarray
    fractions: np.ndarray
    centres: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), int))
    agreement: float = float("nan")
    n_pairs: int = 0


def height_descriptors(
    height: np.ndarray,
    plant_mask: np.ndarray,
    min_pixels: int = 1,
    valid_range_m: tuple[float, float] | None = None,
) -> dict[str, Trait]:
    """Median, p75, p95 and mean height of plant pixels with a height.

    Parameters
    ----------
    height
        float32 height map (m), NaN = none.
    plant_mask
        Boolean plant mask, same shape.
    min_pixels
        Fewest plant pixels with a height needed; fewer gives an empty dict.
    valid_range_m
        ``(low, high)``: only heights in this range count (the plausible range of
        :func:`plausible_height_pct`). A stereo mismatch far behind the ground gives a
        height of minus metres: the percentiles hardly move, but one such pixel in a
        thousand moves the mean by centimetres. None: every finite height.

    Returns
    -------
    dict
        ``{"height_median": (value, "m"), "height_p75": ..., "height_p95": ...,
        "height_mean": ...}``.
    """
    v = np.asarray(height)[plant_mask & np.isfinite(height)]
    if valid_range_m is not None:
        v = v[(v >= valid_range_m[0]) & (v <= valid_range_m[1])]
    if v.size < max(1, min_pixels):
        return {}
    p50, p75, p95 = np.percentile(v, [50, 75, 95])
    return {
        "height_median": (float(p50), "m"),
        "height_p75": (float(p75), "m"),
        "height_p95": (float(p95), "m"),
        "height_mean": (float(np.mean(v)), "m"),
    }


def ear_top_height(height: np.ndarray, ear_mask: np.ndarray, min_pixels: int = 20) -> float:
    """Mean over ear objects of each object's 95th-percentile height (m).

    Parameters
    ----------
    height
        float32 height map (m).
    ear_mask
        Boolean ear mask; objects are its 8-connected components.
    min_pixels
        Objects with fewer pixels with a height are ignored.

    Returns
    -------
    float
        Ear-top height (m), NaN when no object qualifies.
    """
    n, labels = cv2.connectedComponents(np.asarray(ear_mask, np.uint8), connectivity=8)
    finite = np.isfinite(height)
    lab = labels[finite & (labels > 0)]
    val = np.asarray(height)[finite & (labels > 0)]
    if lab.size == 0:
        return float("nan")
    order = np.argsort(lab, kind="stable")
    lab, val = lab[order], val[order]
    starts = np.flatnonzero(np.r_[True, lab[1:] != lab[:-1]])
    ends = np.r_[starts[1:], lab.size]
    tops = [
        np.percentile(val[s:e], 95)
        for s, e in zip(starts, ends, strict=True)
        if e - s >= min_pixels
    ]
    return float(np.mean(tops)) if tops else float("nan")


def plausible_height_pct(
    height: np.ndarray,
    plant_mask: np.ndarray,
    ground_distance_m: float,
    min_distance_m: float = 0.6,
) -> float:
    """Share (%) of plant pixels whose height lies in ``[0, ground_distance - min_distance]``.

    Plant pixels without a height count as implausible (thesis Fig. 13).
    """
    n = int(np.count_nonzero(plant_mask))
    if n == 0:
        return float("nan")
    h = np.asarray(height)[plant_mask]
    top = ground_distance_m - min_distance_m
    ok = np.isfinite(h) & (h >= 0.0) & (h <= top)
    return float(100.0 * np.count_nonzero(ok) / n)


def surface_segments(points: np.ndarray, mask: np.ndarray, max_step_m: float) -> np.ndarray:
    """Split a mask into smooth surface pieces at depth steps.

    A pixel whose depth differs by more than ``max_step_m`` from one of its 4 neighbours
    lies on a depth step (a leaf seen in front of another, or of the soil) and is left
    out; the connected components of what remains are the pieces.

    Parameters
    ----------
    points
        float32 ``H x W x 3`` points (m), NaN = none.
    mask
        Boolean ``H x W`` mask (e.g. leaves).
    max_step_m
        Largest depth difference between neighbouring pixels of one surface (m).

    Returns
    -------
    numpy.ndarray
        int32 ``H x W`` labels, 0 = not part of any piece.
    """
    z = np.asarray(points)[..., 2]
    use = np.asarray(mask, bool) & np.isfinite(z)
    zf = np.where(use, z, np.nan)
    step = np.zeros(use.shape, bool)
    with np.errstate(invalid="ignore"):
        dx = ~(np.abs(zf[:, 1:] - zf[:, :-1]) <= max_step_m)  # NaN neighbour = step
        dy = ~(np.abs(zf[1:, :] - zf[:-1, :]) <= max_step_m)
    step[:, 1:] |= dx
    step[:, :-1] |= dx
    step[1:, :] |= dy
    step[:-1, :] |= dy
    inner = use & ~step
    _, labels = cv2.connectedComponents(inner.astype(np.uint8), connectivity=4)
    return labels.astype(np.int32)


def leaf_angles(
    points: np.ndarray,
    leaf_mask: np.ndarray,
    window: int = 11,
    min_fraction: float = 0.5,
    stride: int = 2,
    bin_deg: float = 10.0,
    up: np.ndarray | None = None,
    max_residual_m: float | None = None,
    max_step_m: float | None = 0.004,
    fit: Literal["ray_ols", "tls"] = "ray_ols",
) -> LeafAngles:
    """Leaf zenith angles from planes fitted to the 3-D points of leaf pixels.

    The leaf mask is first cut into smooth surface pieces at depth steps
    (:func:`surface_segments`); each plane is fitted to the points of a ``window x window``
    neighbourhood that belong to the same piece as the window's centre. Without the cut, a
    window holding two overlapping leaves (or a leaf and the ground) is fitted by a steep
    plane joining the two layers, which biases the mean angle towards 90° (in a dense
    canopy most windows hold several layers).

    Plane fit (``fit``). Stereo points are ``P = z(d) r(u, v)``: the error of the disparity
    ``d`` moves a point along its viewing ray ``r`` (``sigma_z ~ z^2 sigma_d / (b f)``,
    ~3 mm at 1.4 m for the thesis pair and 0.12 px), the lateral error is ~``sigma_z``
    times the window's angular size (< 0.01 mm). ``"ray_ols"`` therefore fits, in a frame
    whose third axis ``w`` is the window's mean ray, ``w = w0 + g . (s, t)`` by least
    squares on the lateral coordinates ``(s, t)``: errors in the regressand only, so the
    gradient ``g`` is unbiased and the normal is ``(-g, 1)``. ``"tls"`` (smallest
    eigenvector of the 3-D covariance) assumes isotropic errors: when ``sigma_z`` is
    comparable to the window's lateral spread (a 7-px window spans +-2 px), the point
    cloud is elongated along the ray and the smallest-variance direction turns
    horizontal, i.e. the fitted planes tilt towards vertical (on the simulator's stereo
    depth: 62° for TLS against 46° for ray OLS, truth 44°). Both agree on exact points.

    Parameters
    ----------
    points
        float32 ``H x W x 3`` points (m) in a camera frame, NaN = none.
    leaf_mask
        Boolean ``H x W`` leaf mask.
    window
        Side of the square pixel window fitted by one plane (px, odd).
    min_fraction
        Share of the window that must be points of the centre's piece.
    stride
        Planes are fitted around every ``stride``-th pixel in x and y.
    bin_deg
        Bin width of the returned distribution (deg).
    up
        Vertical direction in the points' frame; default ``(0, 0, 1)`` (nadir camera: the
        optical axis is vertical).
    max_residual_m
        Windows whose points lie farther than this from their plane (RMS, m) are left out;
        None keeps every fit.
    max_step_m
        Depth step between neighbouring pixels that separates two surfaces (m); None fits
        every leaf point of the window (no cut).
    fit
        ``"ray_ols"`` (least squares along the viewing ray, default) or ``"tls"`` (total
        least squares). ``max_residual_m`` is the RMS distance along the ray for the first,
        to the plane for the second.

    Returns
    -------
    LeafAngles
    """
    up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, float) / np.linalg.norm(up)
    pts = np.asarray(points, np.float32)
    mask = np.asarray(leaf_mask, bool)
    edges = np.arange(0.0, 90.0 + 1e-9, bin_deg)
    if edges[-1] < 90.0:
        edges = np.r_[edges, 90.0]
    empty = LeafAngles(float("nan"), np.zeros(0), edges, np.zeros(len(edges) - 1))
    finite = np.all(np.isfinite(pts), axis=2)
    use = mask & finite
    if not use.any():
        return empty
    if max_step_m is not None:
        labels = surface_segments(pts, use, max_step_m)
    else:
        labels = use.astype(np.int32)
    window = max(3, int(window) | 1)
    r = window // 2
    H, W = use.shape
    cy, cx = np.mgrid[stride // 2 : H : stride, stride // 2 : W : stride]
    keep = labels[cy, cx] > 0
    cy, cx = cy[keep], cx[keep]
    if cy.size == 0:
        return empty
    centre = pts[use].mean(axis=0)
    lab = np.pad(labels, r, constant_values=0)
    p = np.pad(np.where(use[..., None], pts - centre, 0.0), ((r, r), (r, r), (0, 0)))
    need = min_fraction * window * window
    normals, resid, kept = [], [], []
    chunk = max(1, 2_000_000 // (window * window))
    lab_w = np.lib.stride_tricks.sliding_window_view(lab, (window, window))
    p_w = np.lib.stride_tricks.sliding_window_view(p, (window, window), axis=(0, 1))
    for i in range(0, cy.size, chunk):
        yy, xx = cy[i : i + chunk], cx[i : i + chunk]
        same = lab_w[yy, xx] == labels[yy, xx][:, None, None]  # (n, w, w)
        n = same.sum(axis=(1, 2)).astype(np.float64)
        ok = n >= need
        if not ok.any():
            continue
        same, n, yy, xx = same[ok], n[ok], yy[ok], xx[ok]
        q = p_w[yy, xx].astype(np.float64) * same[:, None]  # (n, 3, w, w)
        q = q.reshape(q.shape[0], 3, -1)
        mean = q.sum(axis=2) / n[:, None]
        cov = np.einsum("nip,njp->nij", q, q) / n[:, None, None] - mean[:, :, None] * mean[:, None]
        if fit == "tls":
            vals, vecs = np.linalg.eigh(cov)
            normals.append(vecs[:, :, 0])
            resid.append(np.sqrt(np.maximum(vals[:, 0], 0.0)))
        else:
            nrm_i, res_i = _ray_ols_normals(cov, mean + centre)
            normals.append(nrm_i)
            resid.append(res_i)
        kept.append(np.column_stack([yy, xx]))
    if not normals:
        return empty
    nrm = np.concatenate(normals)
    res = np.concatenate(resid)
    centres = np.concatenate(kept)
    if max_residual_m is not None:
        planar = res <= max_residual_m
        nrm, centres = nrm[planar], centres[planar]
        if nrm.shape[0] == 0:
            return empty
    cosang = np.clip(np.abs(nrm @ up), 0.0, 1.0)
    angles = np.degrees(np.arccos(cosang))
    hist, _ = np.histogram(angles, bins=edges)
    agreement, n_pairs = _neighbour_agreement(nrm, centres, labels, up, window, stride, H, W)
    return LeafAngles(
        float(angles.mean()),
        angles,
        edges,
        hist / max(1, hist.sum()),
        centres.astype(int),
        agreement,
        n_pairs,
    )


def _ray_ols_normals(cov: np.ndarray, mean_pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Plane normals by least squares along each window's mean viewing ray.

    ``cov`` (n, 3, 3) is the covariance of each window's points, ``mean_pts`` (n, 3) their
    mean in the camera frame (camera centre at the origin). Returns unit normals (n, 3) and
    the RMS residual along the ray (n,) (m).
    """
    w = mean_pts / np.linalg.norm(mean_pts, axis=1, keepdims=True)
    # lateral axes: e1 = (w_z, 0, -w_x) is orthogonal to w (non-zero: rays look forward)
    e1 = np.column_stack([w[:, 2], np.zeros(len(w)), -w[:, 0]])
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(w, e1)
    R = np.stack([e1, e2, w], axis=2)  # columns: s, t, w axes in the camera frame
    c = np.einsum("nji,njk,nkl->nil", R, cov, R)  # covariance in the (s, t, w) frame
    a, b, d = c[:, 0, 0], c[:, 0, 1], c[:, 1, 1]
    det = a * d - b * b
    good = det > 1e-12 * np.maximum(a + d, 1e-30) ** 2
    det = np.where(good, det, 1.0)
    gs = (d * c[:, 0, 2] - b * c[:, 1, 2]) / det
    gt = (a * c[:, 1, 2] - b * c[:, 0, 2]) / det
    local = np.column_stack([-gs, -gt, np.ones(len(w))])
    local /= np.linalg.norm(local, axis=1, keepdims=True)
    nrm = np.einsum("nij,nj->ni", R, local)
    res = np.sqrt(np.maximum(c[:, 2, 2] - gs * c[:, 0, 2] - gt * c[:, 1, 2], 0.0))
    if not good.all():  # points on a line in the lateral plane: the TLS normal
        vals, vecs = np.linalg.eigh(cov[~good])
        nrm[~good] = vecs[:, :, 0]
        res[~good] = np.sqrt(np.maximum(vals[:, 0], 0.0))
    return nrm, res


def _neighbour_agreement(
    nrm: np.ndarray,
    centres: np.ndarray,
    labels: np.ndarray,
    up: np.ndarray,
    window: int,
    stride: int,
    H: int,
    W: int,
) -> tuple[float, int]:
    """Share of the spread of the fitted inclination vectors that neighbouring
    non-overlapping windows of one surface piece agree on (see :class:`LeafAngles`)."""
    if nrm.shape[0] < 2:
        return float("nan"), 0
    n = nrm * np.where(nrm @ up < 0, -1.0, 1.0)[:, None]
    s = n - (n @ up)[:, None] * up  # horizontal part: |s| = sin(zenith)
    gy, gx = (centres[:, 0] - stride // 2) // stride, (centres[:, 1] - stride // 2) // stride
    grid = np.full(
        ((H - stride // 2 + stride - 1) // stride, (W - stride // 2 + stride - 1) // stride), -1
    )
    grid[gy, gx] = np.arange(len(gy))
    gap = -(-window // stride)  # grid cells between centres of non-overlapping windows
    pairs = []
    for a, b in ((grid[:, :-gap], grid[:, gap:]), (grid[:-gap, :], grid[gap:, :])):
        ok = (a >= 0) & (b >= 0)
        i, j = a[ok], b[ok]
        same = labels[centres[i, 0], centres[i, 1]] == labels[centres[j, 0], centres[j, 1]]
        pairs.append(np.column_stack([i[same], j[same]]))
    p = np.concatenate(pairs)
    if p.shape[0] == 0:
        return float("nan"), 0
    si, sj = s[p[:, 0]], s[p[:, 1]]
    cross = float(np.mean(np.sum(si * sj, axis=1)))
    power = float(np.mean(0.5 * (np.sum(si * si, axis=1) + np.sum(sj * sj, axis=1))))
    return (cross / power if power > 0 else float("nan")), int(p.shape[0])


def height_traits(
    height: np.ndarray,
    plant_mask: np.ndarray,
    ear_mask: np.ndarray | None = None,
    depth: np.ndarray | None = None,
    ground_distance_m: float | None = None,
    plausible_min_distance_m: float = 0.6,
    min_plant_pixels: int = 100,
    min_ear_pixels: int = 20,
) -> dict[str, Trait]:
    """Height traits of one capture (trait vocabulary of docs/data-format.md).

    With a known ground distance the height descriptors use the plausible heights only
    (``[0, ground - plausible_min_distance_m]``, the pixels ``plausible_height_pct``
    counts), so that stereo mismatches do not reach the mean.

    Parameters
    ----------
    height
        float32 height map (m), NaN = none.
    plant_mask
        Boolean plant mask.
    ear_mask
        Optional boolean ear mask (``ear_top_height``).
    depth
        Optional float32 depth map (m) (``canopy_distance``).
    ground_distance_m
        Camera-ground distance (m) (``plausible_height_pct``).
    plausible_min_distance_m
        Plausible top as a distance below the cameras (m).
    min_plant_pixels, min_ear_pixels
        Smallest samples for the height descriptors and for one ear object.

    Returns
    -------
    dict
        Trait name -> (value, unit); traits that cannot be computed are absent.
    """
    plant_mask = np.asarray(plant_mask, bool)
    known = ground_distance_m is not None and np.isfinite(ground_distance_m)
    valid = (0.0, ground_distance_m - plausible_min_distance_m) if known else None
    out = height_descriptors(height, plant_mask, min_plant_pixels, valid)
    if known and plant_mask.any():
        pct = plausible_height_pct(height, plant_mask, ground_distance_m, plausible_min_distance_m)
        out["plausible_height_pct"] = (pct, "%")
    if depth is not None:
        v = np.asarray(depth)[plant_mask & np.isfinite(depth)]
        if v.size >= min_plant_pixels:
            out["canopy_distance"] = (float(np.median(v)), "m")
    if ear_mask is not None:
        top = ear_top_height(height, np.asarray(ear_mask, bool), min_ear_pixels)
        if np.isfinite(top):
            out["ear_top_height"] = (top, "m")
    return out
