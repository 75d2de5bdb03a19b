"""Gap fraction and leaf-area bookkeeping of a simulated canopy (checks of the scene).

The turbid-medium (Beer-Lambert) law of Monsi & Saeki (1953) gives the probability that a
ray of zenith angle θ crosses a canopy of leaf area index LAI without hitting a leaf::

    P0(θ) = exp(−G(θ) Ω LAI / cos θ)

with G the leaf projection function (mean projection of a unit leaf area on the plane
normal to the ray; 0.5 for a spherical leaf-angle distribution) and Ω the clumping index
of Nilson (1971) (1 for leaves placed at random, < 1 for leaves gathered in shoots and
rows). Winter-wheat rows give an apparent G·Ω of about 0.3-0.45 at nadir (G ≈ 0.5,
Ω ≈ 0.6-0.9). :func:`nadir_gap_fraction` measures P0(0) in a scene with vertical rays;
:func:`leaf_area_stats` gives the scene's own LAI, G(0) and projected area, from which
``Ω = −ln P0 / projected area`` follows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phenofuse.simulate import scene as sc
from phenofuse.simulate.render import Tracer


@dataclass(frozen=True)
class LeafAreaStats:
    """Area bookkeeping of a scene's organs per ground area of its extent.

    Attributes
    ----------
    lai_mesh
        One-sided area of the leaf triangles per ground area (m² m⁻²).
    g0
        Leaf projection at nadir, G(0) = Σ a |n_z| / Σ a over the leaf triangles (area a,
        unit normal n).
    stem_ear_area_index
        Half the surface area of the stems and ears (closed surfaces) per ground area
        (m² m⁻²).
    projected_index
        Vertical projection of every organ per ground area (m² m⁻²): Σ a |n_z| of the leaf
        sheets plus half of it for the closed stems and ears. Organs placed at random would
        give P0(0) = exp(−projected_index).
    """

    lai_mesh: float
    g0: float
    stem_ear_area_index: float
    projected_index: float


def leaf_area_stats(scene: sc.Scene) -> LeafAreaStats:
    """Leaf area index, G(0) and projected area of a scene's mesh over its extent."""
    x0, x1, y0, y1 = scene.extent
    ground = (x1 - x0) * (y1 - y0)
    tri = scene.vertices[scene.faces].astype(float)
    cr = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cr, axis=1)
    proj = 0.5 * np.abs(cr[:, 2])
    leaf = scene.face_organ == sc.LEAF
    other = (scene.face_organ == sc.STEM) | (scene.face_organ == sc.EAR)
    return LeafAreaStats(
        lai_mesh=float(area[leaf].sum() / ground),
        g0=float(proj[leaf].sum() / max(area[leaf].sum(), 1e-20)),
        stem_ear_area_index=float(0.5 * area[other].sum() / ground),
        projected_index=float((proj[leaf].sum() + 0.5 * proj[other].sum()) / ground),
    )


def nadir_gap_fraction(
    scene: sc.Scene,
    tracer: Tracer | None = None,
    half_size: tuple[float, float] = (0.55, 0.445),
    step: float = 0.005,
    centre: tuple[float, float] = (0.0, 0.0),
    organs: tuple[int, ...] | None = None,
) -> float:
    """Share of vertical rays (θ = 0) that reach the soil: the nadir gap fraction P0(0).

    Parameters
    ----------
    scene
        The canopy.
    tracer
        Embree scene of ``scene`` (built when None).
    half_size
        Half width (x) and half height (y) of the sampled ground window (m); the default
        is the thesis master camera's footprint on the soil, 1.10 x 0.89 m at 1.6 m.
    step
        Spacing of the ray grid (m).
    centre
        Window centre in the rig frame (m), under the master camera by default.
    organs
        Only these organ codes block the rays (e.g. ``(sc.LEAF,)``); None: every organ.

    Returns
    -------
    float
        Soil hits / rays.
    """
    if organs is not None:
        keep = np.isin(scene.face_organ, (sc.SOIL, *organs))
        tracer = Tracer(scene.vertices, scene.faces, np.flatnonzero(keep).astype(np.int32))
    elif tracer is None:
        tracer = Tracer(scene.vertices, scene.faces)
    gx = centre[0] + np.arange(-half_size[0], half_size[0], step) + step / 2
    gy = centre[1] + np.arange(-half_size[1], half_size[1], step) + step / 2
    xx, yy = np.meshgrid(gx, gy)
    o = np.stack([xx.ravel(), yy.ravel(), np.zeros(xx.size)], 1).astype(np.float32)
    prim, *_ = tracer.intersect(o, np.broadcast_to(np.float32([0, 0, 1]), o.shape))
    hit = prim >= 0
    return float(np.mean(hit & (scene.face_organ[np.maximum(prim, 0)] == sc.SOIL)))


def beer_lambert_gap(lai: float, g_omega: float, cos_theta: float = 1.0) -> float:
    """Beer-Lambert gap fraction exp(−G Ω LAI / cos θ) (Monsi & Saeki 1953)."""
    return float(np.exp(-g_omega * lai / cos_theta))


__all__ = ["LeafAreaStats", "beer_lambert_gap", "leaf_area_stats", "nadir_gap_fraction"]
