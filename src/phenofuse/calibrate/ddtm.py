"""Distance-dependent transformation matrix (DDTM, thesis Ch. VI §4.3, Eq. 10;
docs/methods/calibration.md#ddtm).

Two routes give the homography ``H(d)`` that maps slave pixels onto master pixels for
objects at distance ``d`` from the master camera:

* **geometry** (:func:`geometric_ddtm`): from calibrated intrinsics and rig poses, the
  homography of the fronto-parallel plane at ``d``
  (:func:`phenofuse.geometry.plane_homography`);
* **target** (:func:`fit_ddtm`, the pure part of ``phenofuse calibrate ddtm``): from matched
  target centroids imaged at many distances (thesis: 1.0-2.2 m every 0.05 m), one homography
  per distance, then each of the 8 coefficients ``h_ij`` regressed on the distance (linear);
  a coefficient whose trend is not significant (p-value of :func:`scipy.stats.linregress`
  above ``alpha``) is kept constant at its median.  R² and RMSE are reported per coefficient
  (thesis Fig. 26).

For a plane, the exact homography is affine in ``1 / d`` (``H = K_m (R + t n^T / d) K_s^-1``),
not in ``d``: ``regressor="inverse_distance"`` (default) fits that exact form and agrees with
the geometric route within a fraction of a pixel; ``"distance"`` is the thesis' choice, whose
straight line misses the convex ``h02(d)`` by several px at the ends of 1.0-2.2 m (the order
of the thesis' RMSE 2.7-8.6 px).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
from scipy import stats

from phenofuse.geometry import PinholeCamera, plane_homography
from phenofuse.params.base import Section
from phenofuse.params.base import field as cfield

#: Names of the 8 free coefficients of a homography normalised with ``h22 = 1``.
COEFFICIENTS = ("h00", "h01", "h02", "h10", "h11", "h12", "h20", "h21")
_INDEX = {name: (int(name[1]), int(name[2])) for name in COEFFICIENTS}

Regressor = Literal["distance", "inverse_distance"]


class DdtmParams(Section):
    """Options of `phenofuse calibrate ddtm`: fit of the distance-dependent homography."""

    alpha: float = cfield(
        0.05,
        description="Significance level of the linear trend of a coefficient against distance; "
        "above it the coefficient is kept constant (median)",
        gt=0,
        lt=1,
    )
    regressor: Regressor = cfield(
        "inverse_distance",
        description="Variable the coefficients are regressed on: 'inverse_distance' (linear "
        "in 1/d, exact for a plane) or 'distance' (the thesis' linear in d, several px off "
        "at the ends of 1.0-2.2 m)",
    )
    min_points: int = cfield(
        4, description="Fewest matched centroids for a homography at one distance", ge=4
    )
    homography_method: Literal["least_squares", "ransac"] = cfield(
        "least_squares",
        description="Homography fit per distance: least squares on all centroids, or RANSAC "
        "(when some centroids may be mismatched)",
    )
    ransac_threshold_px: float = cfield(
        3.0, description="RANSAC reprojection threshold", unit="px", gt=0
    )


@dataclass(frozen=True)
class CoefficientFit:
    """Regression of one homography coefficient on distance.

    Attributes
    ----------
    name : str
        ``"h00"`` ... ``"h21"``.
    varying : bool
        True when the linear trend is significant (p-value <= alpha).
    intercept, slope : float
        ``h = intercept + slope * x`` with ``x = d`` (m) or ``1 / d`` (1/m); for a constant
        coefficient ``slope == 0`` and ``intercept`` is the median.
    r2 : float
        Coefficient of determination of the linear regression (whatever its significance).
    rmse : float
        Root-mean-square residual of the model kept (linear or constant), in the coefficient's
        own unit (px for h02 and h12).
    p_value : float
        Two-sided p-value of the slope (``scipy.stats.linregress``); 1 for a constant series.
    """

    name: str
    varying: bool
    intercept: float
    slope: float
    r2: float
    rmse: float
    p_value: float


@dataclass(frozen=True)
class DdtmModel:
    """A distance-dependent homography slave -> master (Eq. 10).

    Attributes
    ----------
    coefficients : dict[str, CoefficientFit]
        One fit per free coefficient (``COEFFICIENTS``).
    regressor : str
        ``"distance"`` or ``"inverse_distance"``.
    distance_range_m : tuple[float, float]
        Calibrated distance range (m); evaluation outside it extrapolates.
    """

    coefficients: dict[str, CoefficientFit]
    regressor: Regressor = "distance"
    distance_range_m: tuple[float, float] = (1.0, 2.2)

    def homography(self, distance_m: float) -> np.ndarray:
        """The 3 x 3 homography (slave px -> master px) at ``distance_m`` (m), ``h22 = 1``."""
        if not np.isfinite(distance_m) or distance_m <= 0:
            raise ValueError(f"distance must be a positive number of metres, got {distance_m}")
        x = distance_m if self.regressor == "distance" else 1.0 / distance_m
        H = np.eye(3)
        for name, fit in self.coefficients.items():
            H[_INDEX[name]] = fit.intercept + fit.slope * x
        return H

    def to_dict(self) -> dict:
        """JSON-ready description (inverse of :meth:`from_dict`)."""
        return {
            "regressor": self.regressor,
            "distance_range_m": list(self.distance_range_m),
            "coefficients": {n: vars(c).copy() for n, c in self.coefficients.items()},
        }

    @classmethod
    def from_dict(cls, data: dict) -> DdtmModel:
        """Rebuild a model written by :meth:`to_dict`."""
        coefs = {n: CoefficientFit(**c) for n, c in data["coefficients"].items()}
        return cls(coefs, data.get("regressor", "distance"), tuple(data["distance_range_m"]))


@dataclass(frozen=True)
class DdtmFit:
    """Result of :func:`fit_ddtm`.

    Attributes
    ----------
    model : DdtmModel
        The fitted distance-dependent homography.
    distances_m : numpy.ndarray
        Distances used (m), shape (n,).
    homographies : numpy.ndarray
        Per-distance homographies, shape (n, 3, 3).
    reprojection_rmse_px : numpy.ndarray
        Per distance, RMSE (px) of the centroids mapped by the *model* at that distance.
    skipped : list[tuple[float, str]]
        Distances left out and why (too few points, degenerate fit).
    """

    model: DdtmModel
    distances_m: np.ndarray
    homographies: np.ndarray
    reprojection_rmse_px: np.ndarray
    skipped: list[tuple[float, str]] = field(default_factory=list)

    def table(self) -> list[dict]:
        """Per-coefficient report rows (name, varying, intercept, slope, r2, rmse, p_value)."""
        return [vars(c).copy() for c in self.model.coefficients.values()]


def geometric_ddtm(slave: PinholeCamera, master: PinholeCamera, distance_m: float) -> np.ndarray:
    """DDTM from calibrated poses and intrinsics: homography of the plane at ``distance_m``.

    Parameters
    ----------
    slave, master
        Cameras in the rig frame.
    distance_m
        Distance of the canopy plane from the master camera along its optical axis (m).

    Returns
    -------
    numpy.ndarray
        3 x 3 homography slave px -> master px (``h22 = 1``).
    """
    return plane_homography(slave, master, distance_m)


def _apply_h(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    p = np.column_stack([pts, np.ones(len(pts))]) @ H.T
    return p[:, :2] / p[:, 2:3]


def fit_ddtm(
    distances_m: np.ndarray | list[float],
    slave_points: list[np.ndarray],
    master_points: list[np.ndarray],
    params: DdtmParams | None = None,
) -> DdtmFit:
    """Fit a DDTM from matched target centroids imaged at many distances.

    Parameters
    ----------
    distances_m
        Target distance from the master camera for each image pair (m), shape (n,).
    slave_points, master_points
        For each distance, matched centroids in the slave and master images, arrays of
        shape (N_i, 2) in px (x, y); row k of one matches row k of the other. NaN rows (a
        disk not found) are ignored.
    params
        Fit parameters (alpha, regressor...).

    Returns
    -------
    DdtmFit
        Model, per-distance homographies and per-coefficient statistics.

    Raises
    ------
    ValueError
        Fewer than 3 usable distances, or inconsistent inputs.
    """
    p = params or DdtmParams()
    d_all = np.asarray(distances_m, dtype=float).ravel()
    if not (len(d_all) == len(slave_points) == len(master_points)):
        raise ValueError("distances_m, slave_points and master_points need the same length")
    used_d, hs, pairs, skipped = [], [], [], []
    for d, s, m in zip(d_all, slave_points, master_points, strict=True):
        s = np.asarray(s, dtype=float).reshape(-1, 2)
        m = np.asarray(m, dtype=float).reshape(-1, 2)
        if s.shape != m.shape:
            raise ValueError(f"at {d} m: {len(s)} slave points but {len(m)} master points")
        ok = np.all(np.isfinite(s), axis=1) & np.all(np.isfinite(m), axis=1)
        s, m = s[ok], m[ok]
        if len(s) < p.min_points:
            skipped.append((float(d), f"only {len(s)} matched centroids (< {p.min_points})"))
            continue
        method = 0 if p.homography_method == "least_squares" else cv2.RANSAC
        H, _ = cv2.findHomography(s, m, method, p.ransac_threshold_px)
        if H is None or not np.all(np.isfinite(H)) or abs(H[2, 2]) < 1e-12:
            skipped.append((float(d), "degenerate homography"))
            continue
        used_d.append(float(d))
        hs.append(H / H[2, 2])
        pairs.append((s, m))
    if len(used_d) < 3:
        raise ValueError(f"need homographies at >= 3 distances, got {len(used_d)}")
    d = np.array(used_d)
    hs = np.array(hs)
    x = d if p.regressor == "distance" else 1.0 / d
    coefs: dict[str, CoefficientFit] = {}
    for name in COEFFICIENTS:
        y = hs[:, _INDEX[name][0], _INDEX[name][1]]
        scale = max(np.abs(y).max(), 1e-12)
        if np.ptp(y) <= 1e-12 * scale:
            r2, pval, slope, intercept = 0.0, 1.0, 0.0, float(y[0])
        else:
            res = stats.linregress(x, y)
            r2, pval = float(res.rvalue**2), float(res.pvalue)
            slope, intercept = float(res.slope), float(res.intercept)
        varying = bool(np.isfinite(pval) and pval <= p.alpha)
        if not varying:
            slope, intercept = 0.0, float(np.median(y))
        rmse = float(np.sqrt(np.mean((y - (intercept + slope * x)) ** 2)))
        coefs[name] = CoefficientFit(name, varying, intercept, slope, r2, rmse, pval)
    model = DdtmModel(coefs, p.regressor, (float(d.min()), float(d.max())))
    rep = np.array(
        [
            float(np.sqrt(np.mean(np.sum((_apply_h(model.homography(di), s) - m) ** 2, axis=1))))
            for di, (s, m) in zip(d, pairs, strict=True)
        ]
    )
    return DdtmFit(model, d, hs, rep, skipped)


def read_ddtm(path: Path) -> dict[str, DdtmModel]:
    """The DDTM models of a file written by ``phenofuse calibrate ddtm`` (``{slave: model}``).

    Raises
    ------
    OSError, ValueError, KeyError
        When the file is missing or not a DDTM file.
    """
    data = json.loads(Path(path).read_text())
    return {name: DdtmModel.from_dict(d) for name, d in data["slaves"].items()}
