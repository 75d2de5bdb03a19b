"""Procedural 3-D wheat canopy and soil (vectorised, seeded).

The scene is built directly in the rig (master camera) frame: x to the image right, y down
the image, z away from the cameras; the mean soil surface is the plane
``z = camera_height``, and a point's height above the soil is ``camera_height - z``.
Sowing rows run along y, ``row_spacing`` apart.

Organs
------
* **Soil**: a height-field mesh (1 cm grid) with a smooth microrelief and clods; a texture
  field modulates its reflectance.
* **Shoots** (main stem + tillers) per plant: an n-sided stem prism leaning from the vertical.
* **Leaves**: curved, twisted ribbons (V-folded across the midrib) inserted along the stem,
  alternating sides (distichous).  Insertion angle ~ N(mean, sd) from the vertical (semi-erect
  before stem elongation, erect once the stems have elongated; lower ranks flatter), the
  inclination grows by ``bend * s^1.5`` along the leaf (s = 0 base .. 1 tip), twist grows
  linearly.  Leaf area per shoot is LAI / shoot density, split over the ranks; each leaf's
  length and width follow from its area and the length / width ratio, and its width is
  then scaled so that the triangles hold exactly that area (one-sided mesh area per ground
  area = the crop state's LAI).  Senescence runs from the tip of the lowest leaves; disease
  lesions are elliptical spots in leaf (s, w) coordinates.

  The resulting nadir gap fraction follows Beer-Lambert (Monsi & Saeki 1953) with an
  apparent G·Ω of 0.3-0.45 (G(0) ≈ 0.42-0.6, clumping index Ω ≈ 0.6-0.85 from the rows and
  the shoots, Nilson 1971), as wheat in the field: :mod:`phenofuse.simulate.gap`,
  ``benchmarks/gap_fraction.py``, docs/simulator.md.
* **Ears** (from BBCH 51): a spike of spikelets (6-face bipyramids alternating along the rachis,
  optional awns) carried by the stem; the ear axis bends from upright towards 40-80°
  from the vertical as the crop ripens.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import gaussian_filter, map_coordinates

from phenofuse.simulate import spectra
from phenofuse.simulate.crop import CropState
from phenofuse.simulate.params import SceneParams

SOIL, STEM, LEAF, EAR, DAMAGED = 0, 1, 2, 3, 4
ORGAN_NAMES = {SOIL: "soil", STEM: "stem", LEAF: "leaf", EAR: "ear", DAMAGED: "damaged_leaf"}

# material indices (fixed); green leaf materials follow from index FIRST_LEAF_MATERIAL
M_SOIL, M_SENESCENT, M_LESION, M_STEM, M_EAR = 0, 1, 2, 3, 4
FIRST_LEAF_MATERIAL = 5

MAX_SPOTS = 16


@dataclass
class Scene:
    """A triangle mesh with per-face organ labels and the tables needed for shading.

    Attributes (F faces, V vertices, NL leaves, NE ears, M materials, L wavelengths)
    ----------
    vertices : (V, 3) float32 rest positions (m, rig frame)
    faces : (F, 3) int32
    face_organ : (F,) uint8 organ code (SOIL, STEM, LEAF, EAR)
    face_object : (F,) int32 leaf index (leaves), ear index (ears), ``awn_object(ear
        index)`` (< -1) for the awns of an ear, -1 otherwise
    face_material : (F,) int16 material index
    vertex_uv : (V, 2) float32 leaf coordinates (s along 0..1, w across -1..1)
    vertex_sway : (V,) float32 wind displacement weight (0 at the soil)
    vertex_phase : (V,) float32 wind phase (rad)
    leaf_length, leaf_width : (NL,) m
    leaf_area : (NL,) one-sided area of each leaf's triangles (m²); they sum to the crop
        state's LAI times the ground area (up to the sampling of plants and shoots)
    leaf_senescent : (NL,) share of the leaf, from the tip, that is senescent
    leaf_spots : (NL, MAX_SPOTS, 4) spot centre s, w and radii along / across (m); NaN = none
    ear_base, ear_tip : (NE, 3) rig-frame points of each ear's rachis
    rho, tau : (M, L) reflectance and transmittance spectra
    material_names : list of M names
    """

    vertices: np.ndarray
    faces: np.ndarray
    face_organ: np.ndarray
    face_object: np.ndarray
    face_material: np.ndarray
    vertex_uv: np.ndarray
    vertex_sway: np.ndarray
    vertex_phase: np.ndarray
    leaf_length: np.ndarray
    leaf_width: np.ndarray
    leaf_senescent: np.ndarray
    leaf_spots: np.ndarray
    ear_base: np.ndarray
    ear_tip: np.ndarray
    rho: np.ndarray
    tau: np.ndarray
    material_names: list[str]
    camera_height: float
    extent: tuple[float, float, float, float]
    soil_grid: tuple[np.ndarray, np.ndarray, float, float, float]  # relief, texture, x0, y0, step
    wind_direction: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0]))
    wind_amplitude_m: float = 0.0
    wind_frequency_hz: float = 1.0
    crop: dict = field(default_factory=dict)
    leaf_texture_contrast: float = 0.0  # sd of the multiplicative leaf texture (0: none)
    leaf_texture_cell_m: float = 0.0025  # finer octave's cell size across the leaf (m)
    texture: object | None = None  # targets.Texture of a flat target (organ 5), if any
    target_pose: tuple | None = None  # (R, centre) of that target in the rig frame
    leaf_area: np.ndarray | None = None  # (NL,) one-sided leaf area (m²)

    @property
    def n_faces(self) -> int:
        """Number of triangles."""
        return len(self.faces)

    def positions_at(self, t: float) -> np.ndarray:
        """Vertex positions (V, 3) at time ``t`` (s) with the wind sway applied (t = 0: rest)."""
        if self.wind_amplitude_m == 0.0:
            return self.vertices
        if t == 0.0:
            return self.vertices
        disp = (
            self.wind_amplitude_m
            * self.vertex_sway
            * (
                np.sin(2 * np.pi * self.wind_frequency_hz * t + self.vertex_phase)
                - np.sin(self.vertex_phase)
            )
        )
        return (self.vertices + disp[:, None] * self.wind_direction[None, :]).astype(np.float32)

    def soil_height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Soil surface height above the mean soil plane (m) at rig-frame x, y (m)."""
        relief, _, x0, y0, step = self.soil_grid
        return map_coordinates(relief, [(y - y0) / step, (x - x0) / step], order=1, mode="nearest")

    def soil_texture(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Multiplicative soil reflectance texture (≈ 0.7-1.3) at rig-frame x, y."""
        _, tex, x0, y0, step = self.soil_grid
        return map_coordinates(tex, [(y - y0) / step, (x - x0) / step], order=1, mode="nearest")

    def leaf_texture(self, leaf: np.ndarray, uv: np.ndarray) -> np.ndarray:
        """Multiplicative leaf-tissue texture (mean 1) at leaf coordinates ``uv`` of ``leaf``.

        Two octaves of value noise in the leaf's own metric coordinates (m along the
        midrib, m across it), hashed per leaf, so the pattern is fixed to the tissue: both
        stereo cameras, and every other camera, see the same texture at the same surface
        point. Cells are 3x longer along the leaf than across it (vein-parallel streaks).
        The sum has standard deviation ``leaf_texture_contrast`` and is clipped to
        +-3 sd (symmetric, so organ medians keep their material reflectance).
        """
        out = np.ones(len(leaf), np.float32)
        if self.leaf_texture_contrast <= 0 or not len(leaf):
            return out
        along = uv[:, 0] * self.leaf_length[leaf]
        across = uv[:, 1] * (0.5 * self.leaf_width[leaf])
        acc = np.zeros(len(leaf), np.float32)
        for octave, (scale, weight) in enumerate(((1.0, 0.6), (2.5, 0.8))):
            cell = self.leaf_texture_cell_m * scale
            acc += weight * _value_noise(along / (3 * cell), across / cell, leaf, octave)
        # value noise of uniform(-1, 1) lattice values, smoothstep-interpolated, has sd
        # 0.43 per octave (measured on 2e5 points); the weights' root-sum-square is 1
        acc *= np.float32(self.leaf_texture_contrast / 0.43)
        c = 3 * self.leaf_texture_contrast
        out += np.clip(acc, -c, c)
        return out

    def face_normals(self, vertices: np.ndarray | None = None) -> np.ndarray:
        """Unit face normals (F, 3) of the (possibly displaced) vertices."""
        v = self.vertices if vertices is None else vertices
        tri = v[self.faces]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-20)

    def face_areas(self) -> np.ndarray:
        """Triangle areas (F,) (m²)."""
        tri = self.vertices[self.faces].astype(float)
        return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)


def awn_object(ear_index: np.ndarray) -> np.ndarray:
    """``face_object`` of an ear's awns: ``-2 - ear index``.

    Awns are ear tissue (organ ``EAR``: they count as ear pixels) but not part of the ear's
    instance: a wheat-head box or mask covers the spike, as GWHD's labels do (their boxes sit
    on the head with the awns' base, not around the 5-cm awns).
    """
    return (-2 - np.asarray(ear_index)).astype(np.int32)


class _MeshBuilder:
    """Collects vertex / face blocks and their attributes."""

    def __init__(self) -> None:
        self.v, self.f, self.organ, self.obj, self.mat = [], [], [], [], []
        self.uv, self.sway, self.phase = [], [], []
        self.n = 0

    def add(self, verts, faces, organ, obj, mat, uv=None, sway=None, phase=None) -> None:
        verts = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
        faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        nf = len(faces)
        self.v.append(verts)
        self.f.append(faces + self.n)
        self.organ.append(np.broadcast_to(np.asarray(organ, np.uint8), (nf,)).copy())
        self.obj.append(np.broadcast_to(np.asarray(obj, np.int32), (nf,)).copy())
        self.mat.append(np.broadcast_to(np.asarray(mat, np.int16), (nf,)).copy())
        nv = len(verts)
        self.uv.append(np.zeros((nv, 2)) if uv is None else np.asarray(uv).reshape(nv, 2))
        self.sway.append(np.zeros(nv) if sway is None else np.asarray(sway).reshape(nv))
        self.phase.append(np.zeros(nv) if phase is None else np.asarray(phase).reshape(nv))
        self.n += nv

    def arrays(self):
        return (
            np.concatenate(self.v).astype(np.float32),
            np.concatenate(self.f).astype(np.int32),
            np.concatenate(self.organ),
            np.concatenate(self.obj),
            np.concatenate(self.mat),
            np.concatenate(self.uv).astype(np.float32),
            np.concatenate(self.sway).astype(np.float32),
            np.concatenate(self.phase).astype(np.float32),
        )


def _grid_faces(rows: int, cols: int) -> np.ndarray:
    """Two triangles per cell of a rows x cols vertex grid (row-major indices)."""
    r, c = np.mgrid[0 : rows - 1, 0 : cols - 1]
    a = (r * cols + c).ravel()
    b, d, e = a + 1, a + cols, a + cols + 1
    return np.concatenate([np.stack([a, d, b], 1), np.stack([b, d, e], 1)])


def _soil(builder: _MeshBuilder, extent, params: SceneParams, rng: np.random.Generator, H: float):
    x0, x1, y0, y1 = extent
    step = params.soil_grid_m
    nx = int(np.ceil((x1 - x0) / step)) + 1
    ny = int(np.ceil((y1 - y0) / step)) + 1
    relief = gaussian_filter(rng.normal(0, 1, (ny, nx)), 3.0)
    relief *= params.soil_roughness_m / max(relief.std(), 1e-9)
    tex = gaussian_filter(rng.normal(0, 1, (ny, nx)), 1.5)
    tex = 0.10 * tex / max(tex.std(), 1e-9)
    yy, xx = np.mgrid[0:ny, 0:nx]
    n_clods = rng.poisson(params.clods_per_m2 * (x1 - x0) * (y1 - y0))
    cx = rng.uniform(0, nx, n_clods)
    cy = rng.uniform(0, ny, n_clods)
    rad = rng.uniform(1.0, 4.0, n_clods)  # grid cells (cm)
    hgt = rng.uniform(0.004, 0.02, n_clods)
    bright = rng.uniform(0.05, 0.2, n_clods)
    for i in range(n_clods):  # a few dozen clods, each a vectorised window update
        r = int(np.ceil(rad[i] * 2))
        ys, xs = (
            slice(max(int(cy[i]) - r, 0), int(cy[i]) + r + 1),
            slice(max(int(cx[i]) - r, 0), int(cx[i]) + r + 1),
        )
        d2 = ((xx[ys, xs] - cx[i]) ** 2 + (yy[ys, xs] - cy[i]) ** 2) / rad[i] ** 2
        bump = np.clip(1 - d2, 0, None) ** 0.7
        relief[ys, xs] = np.maximum(relief[ys, xs], hgt[i] * bump + relief[ys, xs] * (1 - bump))
        tex[ys, xs] += bright[i] * bump
    tex = np.clip(1.0 + tex, 0.6, 1.45)
    gx = x0 + xx * step
    gy = y0 + yy * step
    verts = np.stack([gx, gy, H - relief], -1).reshape(-1, 3)
    uv = np.stack([gx, gy], -1).reshape(-1, 2)
    builder.add(verts, _grid_faces(ny, nx), SOIL, -1, M_SOIL, uv=uv)
    return relief.astype(np.float32), tex.astype(np.float32), x0, y0, step


def _rot(v: np.ndarray, axis: np.ndarray, ang: np.ndarray) -> np.ndarray:
    """Rotate vectors v (..., 3) about unit axes (..., 3) by angles (...) (Rodrigues)."""
    ang = ang[..., None]
    return (
        v * np.cos(ang)
        + np.cross(axis, v) * np.sin(ang)
        + axis * np.sum(axis * v, -1, keepdims=True) * (1 - np.cos(ang))
    )


def width_profile(s: np.ndarray) -> np.ndarray:
    """Relative leaf width along the leaf (0 base .. 1 tip): narrow base, lanceolate tip."""
    return (1.0 - s**1.8) ** 0.8 * (0.55 + 0.45 * np.minimum(1.0, s / 0.12))


_PROFILE_MEAN = float(np.mean(width_profile(np.linspace(0, 1, 2001))))


def build_scene(
    crop: CropState,
    extent: tuple[float, float, float, float],
    params: SceneParams,
    seed: int,
    layout_seed: int | None = None,
    soil_moisture: float = 0.2,
    wind_speed_m_s: float = 1.0,
) -> Scene:
    """Build the canopy of one capture position.

    Parameters
    ----------
    crop
        Crop state of the plot at the date (LAI, densities, height, chlorophyll ...).
    extent
        (x0, x1, y0, y1) of the patch in the rig frame (m).
    params
        Scene parameters.
    seed
        Seed of the organ-level draws (leaf angles, spots, ...).
    layout_seed
        Seed of plant positions (same plants at every date of a position); ``seed`` if None.
    soil_moisture
        0 (dry) .. 1 (wet): darkens the soil reflectance.
    wind_speed_m_s
        Wind speed (m/s): amplitude of the leaf sway used by :meth:`Scene.positions_at`.
    """
    rng = np.random.default_rng(seed)
    lrng = np.random.default_rng(seed if layout_seed is None else layout_seed)
    H = params.camera_height_m
    x0, x1, y0, y1 = extent
    b = _MeshBuilder()
    soil_grid = _soil(b, extent, params, np.random.default_rng([lrng.integers(2**31), 7]), H)

    # ---- plants along rows (layout seed: positions, shoots) ---------------------------
    rs = params.row_spacing_m
    row_x = np.arange(x0 + lrng.uniform(0, rs), x1, rs)
    per_m = crop.plant_density * rs
    px, py = [], []
    for xr in row_x:
        n = lrng.poisson(per_m * (y1 - y0))
        px.append(xr + lrng.normal(0, 0.006, n))
        py.append(np.sort(lrng.uniform(y0, y1, n)))
    px, py = np.concatenate(px), np.concatenate(py)
    n_plants = len(px) if crop.shoot_density > 0 and crop.lai > 0 else 0
    px, py = px[:n_plants], py[:n_plants]
    mean_shoots = max(crop.shoot_density / crop.plant_density, 1.0)
    n_shoots_pp = 1 + lrng.poisson(mean_shoots - 1.0, n_plants)
    plant_of = np.repeat(np.arange(n_plants), n_shoots_pp)
    rank_in_plant = np.concatenate([np.arange(k) for k in n_shoots_pp] + [np.zeros(0, int)])
    ns = len(plant_of)
    sx = px[plant_of] + lrng.normal(0, 0.006, ns)
    sy = py[plant_of] + lrng.normal(0, 0.006, ns)

    # ---- shoot axes ------------------------------------------------------------------
    ripe = crop.ear_ripeness
    lean_lo, lean_hi = params.tiller_lean_deg
    lean = np.radians(
        np.where(rank_in_plant == 0, 3.0, rng.uniform(lean_lo, lean_hi, ns)) + 10 * ripe
    )
    lean_az = rng.uniform(0, 2 * np.pi, ns)
    axis = np.stack(
        [np.sin(lean) * np.cos(lean_az), np.sin(lean) * np.sin(lean_az), -np.cos(lean)], 1
    )
    height = (
        crop.height
        * np.clip(rng.normal(1.0, 0.07, ns), 0.75, 1.25)
        * np.where(rank_in_plant == 0, 1.0, 0.95)
    )
    eared = crop.bbch >= 51
    ear_len = (
        params.ear_length_m
        * np.clip(rng.normal(1.0, 0.08, ns), 0.7, 1.3)
        * (np.clip((crop.bbch - 51) / 8.0, 0.4, 1.0) if eared else 0.0)
    )
    if eared:
        stem_len = (height - ear_len) / np.cos(lean)
    else:
        stem_len = height * (0.45 if crop.bbch < 30 else 0.75) / np.cos(lean)
    base = np.stack([sx, sy, np.full(ns, H)], 1)
    base[:, 2] = H - np.asarray(_soil_h(soil_grid, sx, sy))
    phase = rng.uniform(0, 2 * np.pi, ns)
    canopy_h = max(crop.height, 0.05)

    def sway_of(p):  # height-squared weight of the wind sway
        return np.clip((H - p[..., 2]) / canopy_h, 0, 1.3) ** 2

    # stems: 5-sided prisms, 3 rings
    nside, nring = 5, 3
    radius = 0.0022 if eared else 0.003
    ref = np.where(np.abs(axis[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    u1 = np.cross(axis, ref)
    u1 /= np.linalg.norm(u1, axis=1, keepdims=True)
    u2 = np.cross(axis, u1)
    ang = np.linspace(0, 2 * np.pi, nside, endpoint=False)
    tt = np.linspace(0, 1, nring)
    ring = (
        base[:, None, None, :]
        + (stem_len[:, None, None, None] * tt[None, :, None, None]) * axis[:, None, None, :]
    )
    ring = ring + radius * (
        np.cos(ang)[None, None, :, None] * u1[:, None, None, :]
        + np.sin(ang)[None, None, :, None] * u2[:, None, None, :]
    )
    sf = []
    for r in range(nring - 1):
        for k in range(nside):
            a, bb = r * nside + k, r * nside + (k + 1) % nside
            sf += [(a, a + nside, bb), (bb, a + nside, bb + nside)]
    sf = np.array(sf)
    nvs = nring * nside
    stem_faces = (sf[None] + (np.arange(ns) * nvs)[:, None, None]).reshape(-1, 3)
    stem_v = ring.reshape(-1, 3)
    b.add(stem_v, stem_faces, STEM, -1, M_STEM, sway=sway_of(stem_v), phase=np.repeat(phase, nvs))
    top = base + stem_len[:, None] * axis

    # ---- leaves ----------------------------------------------------------------------
    n_leaf = 4 if crop.bbch < 30 else (4 if not eared else 3)
    shoot_area = crop.lai / max(crop.shoot_density, 1.0)  # m² per shoot
    rank_w = np.array([0.7, 0.9, 1.0, 0.85])[-n_leaf:] if n_leaf <= 4 else np.ones(n_leaf)
    rank_w = rank_w / rank_w.sum()
    nl = ns * n_leaf
    li_shoot = np.repeat(np.arange(ns), n_leaf)
    li_rank = np.tile(np.arange(n_leaf), ns)
    area = shoot_area * rank_w[li_rank] * np.clip(rng.normal(1, 0.15, nl), 0.5, 1.6)
    ratio = params.leaf_length_width_ratio * np.clip(rng.normal(1, 0.1, nl), 0.7, 1.3)
    L = np.sqrt(area * ratio / _PROFILE_MEAN)
    W = L / ratio
    # insertion height along the stem
    top_node = np.where(eared, np.maximum(stem_len - 0.18, 0.3 * stem_len), stem_len)
    frac = (0.25 + 0.75 * (li_rank + 1) / n_leaf) if n_leaf > 1 else np.ones(nl)
    if crop.bbch < 30:
        frac = 0.3 + 0.7 * (li_rank + 1) / n_leaf
    node = base[li_shoot] + (top_node[li_shoot] * frac)[:, None] * axis[li_shoot]
    erect = float(np.clip((crop.bbch - 30.0) / 7.0, 0.0, 1.0))
    incl_mean = params.leaf_inclination_young_deg + erect * (
        params.leaf_inclination_mean_deg - params.leaf_inclination_young_deg
    )
    theta0 = np.radians(np.clip(rng.normal(incl_mean, params.leaf_inclination_sd_deg, nl), 3, 85))
    theta0 = theta0 + np.radians(8.0) * (n_leaf - 1 - li_rank)  # lower leaves flatter
    bend = np.radians(params.leaf_bend_deg) * np.clip(L / 0.25, 0.3, 1.6) * (1 + 0.4 * ripe)
    az = rng.uniform(0, 2 * np.pi, ns)[li_shoot] + np.pi * li_rank + rng.normal(0, 0.45, nl)
    twist = np.radians(params.leaf_twist_deg) * rng.uniform(-1, 1, nl)
    nseg = params.leaf_segments
    s = np.linspace(0, 1, nseg + 1)
    th = np.minimum(theta0[:, None] + bend[:, None] * s[None] ** 1.5, np.radians(175))
    ca, sa = np.cos(az)[:, None], np.sin(az)[:, None]
    d = np.stack([np.sin(th) * ca, np.sin(th) * sa, -np.cos(th)], -1)  # (nl, nseg+1, 3)
    ds = (L / nseg)[:, None, None]
    mid = node[:, None, :] + np.concatenate(
        [np.zeros((nl, 1, 3)), np.cumsum(0.5 * (d[:, 1:] + d[:, :-1]) * ds, axis=1)], 1
    )
    e = np.stack([-np.sin(az), np.cos(az), np.zeros(nl)], -1)[:, None, :].repeat(nseg + 1, 1)
    e = _rot(e, d, twist[:, None] * s[None])
    nrm = np.cross(d, e)
    half = (0.5 * W)[:, None] * width_profile(s)[None]
    fold = np.radians(20.0)
    left = mid - (half * np.cos(fold))[..., None] * e + (half * np.sin(fold))[..., None] * nrm
    right = mid + (half * np.cos(fold))[..., None] * e + (half * np.sin(fold))[..., None] * nrm
    lv = np.stack([left, mid, right], 2)  # (nl, nseg+1, 3, 3)
    lf = []
    for j in range(nseg):
        for k in range(2):
            a = j * 3 + k
            lf += [(a, a + 3, a + 1), (a + 3, a + 4, a + 1)]
    lf = np.array(lf)
    # leaf-area accounting: the ribbon's triangles (piecewise-linear width profile, curved
    # and twisted midrib) hold ~1.5 % less area than L W <profile>; widen every leaf so that
    # its one-sided mesh area is the drawn area and the mesh LAI is the crop state's LAI
    # (the triangle areas are linear in the half-width up to the twist between rows: < 0.1 %)
    tri = lv.reshape(nl, (nseg + 1) * 3, 3)[:, lf]  # (nl, nseg*4, 3 vertices, 3)
    mesh_area = 0.5 * np.linalg.norm(
        np.cross(tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0]), axis=-1
    ).sum(1)
    widen = area / np.maximum(mesh_area, 1e-12)
    lv = mid[:, :, None, :] + widen[:, None, None, None] * (lv - mid[:, :, None, :])
    W = W * widen
    nvl = (nseg + 1) * 3
    leaf_faces = (lf[None] + (np.arange(nl) * nvl)[:, None, None]).reshape(-1, 3)
    uv = np.stack(np.broadcast_arrays(s[:, None], np.array([-1.0, 0.0, 1.0])[None, :]), -1)
    uv = np.broadcast_to(uv[None], (nl, nseg + 1, 3, 2)).reshape(-1, 2)

    # leaf chlorophyll: upper leaves greener; materials quantised to 2 µg/cm²
    cab = (
        crop.chlorophyll
        * (0.85 + 0.15 * (li_rank + 1) / n_leaf)
        * np.clip(rng.normal(1, 0.06, nl), 0.7, 1.3)
    )
    cab_q = np.clip(np.round(cab / 2) * 2, 2, 90)
    levels, leaf_mat = np.unique(cab_q, return_inverse=True)
    leaf_face_mat = np.repeat(FIRST_LEAF_MATERIAL + leaf_mat, nseg * 4)
    leaf_face_obj = np.repeat(np.arange(nl), nseg * 4)
    lv_flat = lv.reshape(-1, 3)
    b.add(
        lv_flat,
        leaf_faces,
        LEAF,
        leaf_face_obj,
        leaf_face_mat,
        uv=uv,
        sway=sway_of(lv_flat),
        phase=np.repeat(phase[li_shoot], nvl),
    )

    # senescence from the tip, lowest leaves first; green share ≈ 1 - crop senescence
    sen = crop.senescence
    rank_rel = li_rank / max(n_leaf - 1, 1)
    leaf_sen = np.clip(sen * 1.6 - 0.6 * rank_rel + rng.normal(0, 0.05, nl), 0, 1)
    leaf_sen = np.where(sen > 0, leaf_sen, 0.0)

    # disease lesions: elliptical spots, more on lower leaves
    spots = np.full((nl, MAX_SPOTS, 4), np.nan)
    if crop.lesion_cover > 0:
        ra = rng.uniform(0.003, 0.006, (nl, MAX_SPOTS))
        rb = ra * rng.uniform(0.35, 0.6, (nl, MAX_SPOTS))
        weight = 1.5 - rank_rel
        n_sp = rng.poisson(
            np.clip(crop.lesion_cover * weight * area / (np.pi * 0.0045 * 0.0022), 0, MAX_SPOTS)
        )
        n_sp = np.minimum(n_sp, MAX_SPOTS)
        use = np.arange(MAX_SPOTS)[None, :] < n_sp[:, None]
        spots[..., 0] = np.where(use, rng.uniform(0.05, 0.95, (nl, MAX_SPOTS)), np.nan)
        spots[..., 1] = np.where(use, rng.uniform(-0.8, 0.8, (nl, MAX_SPOTS)), np.nan)
        spots[..., 2] = np.where(use, ra, np.nan)
        spots[..., 3] = np.where(use, rb, np.nan)

    # ---- ears ------------------------------------------------------------------------
    ear_base = np.zeros((0, 3))
    ear_tip = np.zeros((0, 3))
    if eared:
        nspk = params.spikelets_per_ear
        bend_e = np.radians(rng.uniform(2, 10, ns) + ripe * rng.uniform(35, 75, ns))
        bend_dir = lean_az + rng.normal(0, 0.3, ns)
        horiz = np.stack([np.cos(bend_dir), np.sin(bend_dir), np.zeros(ns)], 1)
        ear_ax = axis * np.cos(bend_e)[:, None] + horiz * np.sin(bend_e)[:, None]
        ear_ax /= np.linalg.norm(ear_ax, axis=1, keepdims=True)
        # short peduncle bend: ear starts at the stem top
        ear_base = top
        ear_tip = top + ear_len[:, None] * ear_ax
        fdir = np.cross(
            ear_ax,
            np.where(
                np.abs(ear_ax[:, 2:3]) < 0.9, np.array([[0, 0, 1.0]]), np.array([[1.0, 0, 0]])
            ),
        )
        fdir /= np.linalg.norm(fdir, axis=1, keepdims=True)
        fdir = _rot(fdir, ear_ax, rng.uniform(0, np.pi, ns))
        gdir = np.cross(ear_ax, fdir)
        k = np.arange(nspk)
        side = np.where(k % 2 == 0, 1.0, -1.0)
        tpos = (k + 0.5) / nspk
        scale = (0.75 + 0.35 * np.sin(np.pi * tpos))[None, :] * (ear_len / params.ear_length_m)[
            :, None
        ] ** 0.5
        centre = (
            ear_base[:, None, :]
            + (ear_len[:, None] * tpos[None, :])[..., None] * ear_ax[:, None, :]
        )
        centre = centre + (0.0018 * side)[None, :, None] * fdir[:, None, :]
        tilt = np.radians(28.0)
        sa_ = ear_ax[:, None, :] * np.cos(tilt) + (side[None, :, None] * fdir[:, None, :]) * np.sin(
            tilt
        )
        sf_ = side[None, :, None] * fdir[:, None, :] * np.cos(tilt) - ear_ax[:, None, :] * np.sin(
            tilt
        )
        a_, b_, c_ = 0.0045 * scale, 0.0042 * scale, 0.0032 * scale
        gd = np.broadcast_to(gdir[:, None, :], centre.shape)
        oct_v = np.stack(
            [
                centre + a_[..., None] * sa_,
                centre - 0.6 * a_[..., None] * sa_,
                centre + b_[..., None] * sf_,
                centre + c_[..., None] * gd,
                centre - c_[..., None] * gd,
            ],
            2,
        )  # (ns, nspk, 5, 3): tip, base and a triangular ring -> a 6-face bipyramid
        of = np.array([(0, 2, 3), (0, 3, 4), (0, 4, 2), (1, 3, 2), (1, 4, 3), (1, 2, 4)])
        nve = nspk * 5
        idx = (of[None, :, :] + (np.arange(nspk) * 5)[:, None, None]).reshape(-1, 3)
        ear_faces = (idx[None] + (np.arange(ns) * nve)[:, None, None]).reshape(-1, 3)
        ev = oct_v.reshape(-1, 3)
        b.add(
            ev,
            ear_faces,
            EAR,
            np.repeat(np.arange(ns), nspk * 6),
            M_EAR,
            sway=sway_of(ev),
            phase=np.repeat(phase, nve),
        )
        if params.awns:
            tipp = centre + a_[..., None] * sa_
            awn_dir = sa_ * 0.8 + ear_ax[:, None, :] * 0.6
            awn_dir /= np.linalg.norm(awn_dir, axis=-1, keepdims=True)
            w_ = 0.0006 * gd
            av = np.stack([tipp - w_, tipp + w_, tipp + params.awn_length_m * awn_dir], 2).reshape(
                -1, 3
            )
            af = np.arange(len(av)).reshape(-1, 3)
            b.add(
                av,
                af,
                EAR,
                awn_object(np.repeat(np.arange(ns), nspk)),
                M_EAR,
                sway=sway_of(av),
                phase=np.repeat(phase, nspk * 3),
            )

    V, F, organ, obj, mat, uvs, sway, ph = b.arrays()

    # ---- materials -------------------------------------------------------------------
    rho, tau, names = [], [], []
    for name, (r, t) in [
        ("soil", (spectra.soil_reflectance(soil_moisture), np.zeros_like(spectra.WAVELENGTHS))),
        ("senescent", spectra.senescent_optics()),
        ("lesion", spectra.lesion_optics()),
        ("stem", spectra.stem_optics(crop.chlorophyll * (1 - crop.senescence))),
        ("ear", spectra.ear_optics(ripe)),
    ]:
        rho.append(r)
        tau.append(t)
        names.append(name)
    for c in levels:
        r, t = spectra.leaf_optics(c)
        rho.append(r)
        tau.append(t)
        names.append(f"leaf_cab{int(c)}")
    if crop.senescence > 0.6:  # ripening stems turn yellow too
        rho[M_STEM] = 0.3 * rho[M_STEM] + 0.7 * spectra.ear_optics(ripe)[0]

    wdir = rng.uniform(0, 2 * np.pi)
    return Scene(
        vertices=V,
        faces=F,
        face_organ=organ,
        face_object=obj,
        face_material=mat,
        vertex_uv=uvs,
        vertex_sway=sway,
        vertex_phase=ph,
        leaf_length=L.astype(np.float32),
        leaf_width=W.astype(np.float32),
        leaf_senescent=leaf_sen.astype(np.float32),
        leaf_spots=spots.astype(np.float32),
        ear_base=ear_base.astype(np.float64),
        ear_tip=ear_tip.astype(np.float64),
        rho=np.array(rho),
        tau=np.array(tau),
        material_names=names,
        camera_height=H,
        extent=tuple(extent),
        soil_grid=soil_grid,
        wind_direction=np.array([np.cos(wdir), np.sin(wdir), 0.0]),
        wind_amplitude_m=params.wind_amplitude_m * wind_speed_m_s,
        wind_frequency_hz=params.wind_frequency_hz,
        crop=crop.as_dict(),
        leaf_area=area.astype(np.float32),
        leaf_texture_contrast=params.leaf_texture_contrast,
        leaf_texture_cell_m=params.leaf_texture_cell_m,
    )


def _hash01(i: np.ndarray, j: np.ndarray, k: np.ndarray, salt: int) -> np.ndarray:
    """Uniform(-1, 1) float32 from integer lattice coordinates (i, j) of object k (uint32 hash)."""
    h = i.astype(np.uint32) * np.uint32(73856093)
    h ^= j.astype(np.uint32) * np.uint32(19349663)
    h ^= k.astype(np.uint32) * np.uint32(83492791) + np.uint32(salt * 2654435761 % 2**32)
    h ^= h >> np.uint32(13)
    h *= np.uint32(0x5BD1E995)
    h ^= h >> np.uint32(15)
    return (h >> np.uint32(8)).astype(np.float32) * np.float32(2.0 / 2**24) - np.float32(1.0)


def _value_noise(x: np.ndarray, y: np.ndarray, k: np.ndarray, salt: int) -> np.ndarray:
    """Smooth value noise in (-1, 1) at lattice coordinates (x, y), independent per object k."""
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64)
    ix, iy = np.floor(x), np.floor(y)
    fx, fy = (x - ix).astype(np.float32), (y - iy).astype(np.float32)
    fx = fx * fx * (3 - 2 * fx)
    fy = fy * fy * (3 - 2 * fy)
    ix = ix.astype(np.int64)
    iy = iy.astype(np.int64)
    with np.errstate(over="ignore"):
        v00 = _hash01(ix, iy, k, salt)
        v10 = _hash01(ix + 1, iy, k, salt)
        v01 = _hash01(ix, iy + 1, k, salt)
        v11 = _hash01(ix + 1, iy + 1, k, salt)
    a = v00 + (v10 - v00) * fx
    b = v01 + (v11 - v01) * fx
    return a + (b - a) * fy


def _soil_h(soil_grid, x, y):
    relief, _, x0, y0, step = soil_grid
    return map_coordinates(relief, [(y - y0) / step, (x - x0) / step], order=1, mode="nearest")
