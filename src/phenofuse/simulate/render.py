"""Ray-cast rendering of a scene by every camera of the rig (Embree via ``embreex``).

Light transport (per pixel, per spectral channel c, documented approximation)
------------------------------------------------------------------------------
A camera ray hits a triangle (exact first hit, Embree).  With n the face normal turned
towards the viewer, s the sun direction, ``lit`` the result of a shadow ray towards the sun,
V the cosine-weighted sky visibility at the point and ``n_up`` the upward component of n::

    pi L_c = rho_dir Edir_c max(n.s, 0) lit             (direct, reflected)
           + tau_dir Edir_c max(-n.s, 0) lit            (direct, transmitted by a leaf)
           + rho_dif Edif_c V (1 + n_up) / 2            (sky, viewed side)
           + tau_dif Edif_c V (1 - n_up) / 2            (sky, through the leaf)
           + (rho + tau) k (1 - V) omega_c Eglob_c      (light scattered by the canopy)

``Edir_c``/``Edif_c`` are the channel integrals of the direct-normal and diffuse spectra,
``rho_dir`` the material reflectance weighted by the direct spectrum in the channel (and so
on), ``omega_c`` the single-scattering albedo (rho + tau) of the canopy's mean leaf and
``k = LightParams.canopy_scattering``.  The rendered quantity is the *effective
reflectance* ``rho_eff = pi L_c / Eglob_c`` (what a Lambertian target would reflect to give
that radiance under the horizontal global irradiance Eglob_c measured by the ILS), so that a
sunlit horizontal surface of reflectance rho renders exactly rho_eff = rho.

Sky visibility V comes from an irradiance volume: a 3-D grid of points (``sky_grid_m``)
each casting ``sky_rays`` fixed cosine-weighted rays towards the sky; V at a hit point is
its trilinear interpolation.
"""

from __future__ import annotations

from concurrent.futures import Executor
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import map_coordinates

from phenofuse.geometry import PinholeCamera
from phenofuse.meteo import vpd_kpa
from phenofuse.simulate import scene as sc
from phenofuse.simulate.light import Light

TARGET = 5  # organ code of flat textured targets (panel, chessboard, disk plate)
#: rays per Embree call when a query is split over worker threads
_CHUNK = 131072


class Tracer:
    """Embree scene of a triangle mesh: batched first-hit and occlusion queries.

    Every query is one call of ``embreex.rtcore_scene.EmbreeScene.run`` on contiguous
    float32 arrays (Embree releases the GIL); a query given an executor is split into chunks
    run on its worker threads (never pass the executor a query itself runs on).

    Parameters
    ----------
    vertices
        (V, 3) float vertex positions (m).
    faces
        (F, 3) int triangle indices.
    face_ids
        Optional subset of face indices to build the scene from (see
        :func:`swept_frustum_faces`); hits still report indices into ``faces``.
    """

    def __init__(
        self, vertices: np.ndarray, faces: np.ndarray, face_ids: np.ndarray | None = None
    ) -> None:
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        self._scene = rtcore_scene.EmbreeScene()
        self._ids = None if face_ids is None else np.append(face_ids, -1).astype(np.int32)
        used = faces if face_ids is None else faces[face_ids]
        if len(used) == 0:  # Embree needs a geometry: one degenerate triangle hits nothing
            used = np.zeros((1, 3), np.int32)
            self._ids = np.array([-1, -1], np.int32)
        TriangleMesh(
            self._scene,
            np.ascontiguousarray(vertices, np.float32),
            np.ascontiguousarray(used, np.int32),
        )
        self._scene.run(np.zeros((1, 3), np.float32), np.array([[0, 0, 1]], np.float32))  # commit

    @staticmethod
    def _map(job, n: int, pool: Executor | None) -> None:
        if pool is None or n <= _CHUNK:
            job((0, n))
        else:
            list(pool.map(job, [(i, min(i + _CHUNK, n)) for i in range(0, n, _CHUNK)]))

    def intersect(
        self, origins: np.ndarray, directions: np.ndarray, pool: Executor | None = None
    ) -> tuple[np.ndarray, ...]:
        """First hits of rays: (face id or -1, distance t, barycentric u, barycentric v).

        ``origins`` is (N, 3) or a single (3,) origin shared by every ray (not copied).
        """
        d = np.ascontiguousarray(directions, np.float32)
        o = np.asarray(origins, np.float32)
        o = np.broadcast_to(o, d.shape) if o.ndim == 1 else np.ascontiguousarray(o)
        n = len(d)
        prim = np.empty(n, np.int32)
        tfar = np.empty(n, np.float32)
        u = np.empty(n, np.float32)
        v = np.empty(n, np.float32)

        def job(span):
            a, b = span
            r = self._scene.run(o[a:b], d[a:b], output=1)
            prim[a:b], tfar[a:b], u[a:b], v[a:b] = r["primID"], r["tfar"], r["u"], r["v"]

        self._map(job, n, pool)
        if self._ids is not None:
            prim = self._ids[prim]  # -1 (miss) indexes the appended -1
        return prim, tfar, u, v

    def occluded(
        self, origins: np.ndarray, directions: np.ndarray, pool: Executor | None = None
    ) -> np.ndarray:
        """True where a ray hits anything (shadow / visibility test).

        ``directions`` is (N, 3) or a single (3,) direction shared by every ray.
        """
        o = np.ascontiguousarray(origins, np.float32)
        d = np.asarray(directions, np.float32)
        d = np.broadcast_to(d.reshape(-1), o.shape) if d.size == 3 else np.ascontiguousarray(d)
        n = len(o)
        out = np.empty(n, bool)

        def job(span):
            a, b = span
            out[a:b] = self._scene.run(o[a:b], d[a:b], query="OCCLUDED") != -1

        self._map(job, n, pool)
        return out


def swept_frustum_faces(
    cams: list[PinholeCamera],
    vertices: np.ndarray,
    faces: np.ndarray,
    sun_rig: np.ndarray,
    distort: bool,
    margin_m: float = 1e-3,
) -> np.ndarray:
    """Indices of the faces that can matter to some cameras: hit by a pixel ray or on the
    way to the sun from a surface point in view (conservative, so the renders are exact).

    A camera's view is the pyramid K with apex C bounded by its border pixels' rays; the
    shadow rays from points of K run in ``K + t s`` (t >= 0, s = sun direction).  With the
    outward side-plane normals ``n_i`` and ``m_i`` the smallest ``n_i (v - C)`` over the
    face's vertices v, a face that meets that swept set satisfies, for some t >= 0,
    ``m_i - margin <= t n_i s`` for every i; faces failing it are dropped.  The margin
    covers the shadow rays' offset from the surface.

    Parameters
    ----------
    cams
        The cameras.
    vertices
        (V, 3) vertex positions (m).
    faces
        (F, 3) triangle indices.
    sun_rig
        Unit vector towards the sun (rig frame); below the horizon only the views count.
    distort
        The cameras cast their rays through their lens distortion.
    margin_m
        Slack (m).

    Returns
    -------
    numpy.ndarray
        Sorted face indices.
    """
    s = np.asarray(sun_rig, float) if sun_rig[2] < 0 else np.zeros(3)
    v = np.asarray(vertices, np.float32)
    keep = np.zeros(len(faces), bool)
    for cam in cams:
        W, H = cam.width, cam.height
        e = np.arange(-1, max(W, H) + 1, 4.0)
        ex, ey = np.clip(e, -0.5, W - 0.5), np.clip(e, -0.5, H - 0.5)
        border = np.concatenate(
            [
                np.column_stack([ex, np.full(len(e), -0.5)]),
                np.column_stack([ex, np.full(len(e), H - 0.5)]),
                np.column_stack([np.full(len(e), -0.5), ey]),
                np.column_stack([np.full(len(e), W - 0.5), ey]),
            ]
        )
        d = cam.rays(border, undistort=distort) @ cam.R  # camera frame
        xn, yn = d[:, 0] / d[:, 2], d[:, 1] / d[:, 2]
        pad = 0.01  # ~0.6 deg of slack around the border rays
        planes = np.array(
            [
                [1.0, 0.0, -(xn.max() + pad)],
                [-1.0, 0.0, xn.min() - pad],
                [0.0, 1.0, -(yn.max() + pad)],
                [0.0, -1.0, yn.min() - pad],
            ]
        )
        normals = planes / np.linalg.norm(planes, axis=1, keepdims=True) @ cam.R.T  # rig frame
        pv = v @ normals.T.astype(np.float32) - np.float32(normals @ cam.C + margin_m)
        a = np.minimum(np.minimum(pv[faces[:, 0]], pv[faces[:, 1]]), pv[faces[:, 2]])  # (F, 4)
        b = normals @ s
        lo = np.zeros(len(faces), np.float32)
        hi = np.full(len(faces), np.inf, np.float32)
        ok = np.ones(len(faces), bool)
        for i in range(4):
            if b[i] > 1e-9:
                np.maximum(lo, a[:, i] / np.float32(b[i]), out=lo)
            elif b[i] < -1e-9:
                np.minimum(hi, a[:, i] / np.float32(b[i]), out=hi)
            else:
                ok &= a[:, i] <= 0
        keep |= ok & (lo <= hi)
    return np.flatnonzero(keep)


def hemisphere_directions(k: int) -> np.ndarray:
    """k fixed cosine-weighted directions of the upper hemisphere (rig frame, up = -z)."""
    i = np.arange(k) + 0.5
    r = np.sqrt(i / k)
    phi = i * np.pi * (3 - np.sqrt(5))
    return np.stack([r * np.cos(phi), r * np.sin(phi), -np.sqrt(1 - r**2)], 1)


@dataclass
class SkyVolume:
    """Cosine-weighted sky visibility on a regular grid (x, y, height)."""

    values: np.ndarray  # (nh, ny, nx)
    x0: float
    y0: float
    h0: float
    step: float
    hstep: float
    camera_height: float

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """Trilinear sky visibility (0..1) at rig-frame points (N, 3)."""
        h = self.camera_height - points[:, 2]
        coords = [
            (h - self.h0) / self.hstep,
            (points[:, 1] - self.y0) / self.step,
            (points[:, 0] - self.x0) / self.step,
        ]
        return np.clip(map_coordinates(self.values, coords, order=1, mode="nearest"), 0, 1)


def sky_volume(
    tracer: Tracer, scene: sc.Scene, step: float, rays: int, pool: Executor | None = None
) -> SkyVolume:
    """Sky visibility volume of a scene from its canopy top down to the soil."""
    x0, x1, y0, y1 = scene.extent
    top = float(np.max(scene.camera_height - scene.vertices[:, 2])) + 0.02
    hstep = 0.03
    hs = np.arange(0.004, top + hstep, hstep)
    xs = np.arange(x0, x1 + step / 2, step)
    ys = np.arange(y0, y1 + step / 2, step)
    hh, yy, xx = np.meshgrid(hs, ys, xs, indexing="ij")
    pts = np.stack([xx.ravel(), yy.ravel(), scene.camera_height - hh.ravel()], 1)
    dirs = hemisphere_directions(rays)
    occ = tracer.occluded(np.repeat(pts, rays, 0), np.tile(dirs, (len(pts), 1)), pool)
    vis = 1.0 - occ.reshape(len(pts), rays).mean(1)
    return SkyVolume(
        vis.reshape(hh.shape).astype(np.float32), x0, y0, hs[0], step, hstep, scene.camera_height
    )


@dataclass
class ChannelLight:
    """Channel integrals of the light and material optics for one camera.

    Arrays have a leading channel axis C; material arrays are (M, C).
    """

    e_dir: np.ndarray  # direct normal (W m-2) per channel
    e_dif: np.ndarray  # diffuse horizontal
    e_glob: np.ndarray  # global horizontal (what the ILS sees)
    rho_dir: np.ndarray
    rho_dif: np.ndarray
    tau_dir: np.ndarray
    tau_dif: np.ndarray
    omega: np.ndarray  # canopy single-scattering albedo


def channel_light(weights: np.ndarray, light: Light, scene: sc.Scene) -> ChannelLight:
    """Integrate light and material spectra against channel weights (C, L) on 1-nm steps."""
    mu = max(np.cos(np.radians(light.sun_zenith_deg)), 0.0)
    dni, dhi = light.direct_normal, light.diffuse
    e_dir = weights @ dni
    e_dif = weights @ dhi
    e_glob = e_dir * mu + e_dif
    safe = lambda x: np.where(x > 0, x, 1.0)  # noqa: E731
    rho_dir = (scene.rho * dni) @ weights.T / safe(e_dir)
    rho_dif = (scene.rho * dhi) @ weights.T / safe(e_dif)
    tau_dir = (scene.tau * dni) @ weights.T / safe(e_dir)
    tau_dif = (scene.tau * dhi) @ weights.T / safe(e_dif)
    glob = dni * mu + dhi
    leaf_mats = [i for i, n in enumerate(scene.material_names) if n.startswith("leaf_")]
    if leaf_mats:
        leaf = scene.rho[leaf_mats] + scene.tau[leaf_mats]
        omega = (leaf.mean(0) * glob) @ weights.T / safe(e_glob)
    else:
        omega = np.zeros(len(weights))
    return ChannelLight(e_dir, e_dif, e_glob, rho_dir, rho_dif, tau_dir, tau_dif, omega)


@dataclass
class CameraRender:
    """Noise-free truth of one camera view (H x W rasters)."""

    reflectance: np.ndarray  # (H, W, C) float32 effective reflectance rho_eff
    depth: np.ndarray  # (H, W) float32 camera-frame z (m), NaN = no hit
    labels: np.ndarray  # (H, W) uint8 organ code (scene.SOIL .. scene.DAMAGED)
    #: (H, W) bool direct sun reaches the viewed face (a back-lit leaf, lit on its far face,
    #: is not: an image shows it dark, lit only by transmission)
    sunlit: np.ndarray
    temperature: np.ndarray  # (H, W) float32 true surface temperature (°C)
    emissivity: np.ndarray  # (H, W) float32
    sky_view: np.ndarray  # (H, W) float32
    ear_id: np.ndarray  # (H, W) int32 ear instance (-1 none)
    face: np.ndarray  # (H, W) int32 triangle id (-1 none)
    bary: np.ndarray  # (H, W, 2) float32 barycentric u, v
    normal_zenith_deg: np.ndarray  # (H, W) float32 zenith angle of the surface normal
    points: np.ndarray  # (H, W, 3) float32 rig-frame hit points


@dataclass
class ThermalInputs:
    """Inputs of the organ temperature model (°C, kPa, W m-2)."""

    air_temperature_c: float
    vpd_kpa: float
    water_stress: float
    sky_temperature_c: float
    soil_moisture: float

    @classmethod
    def from_weather(
        cls,
        air_temperature_c: float,
        relative_humidity_pct: float,
        cloudiness: float,
        water_stress: float,
        soil_moisture: float,
    ) -> ThermalInputs:
        """From the weather: VPD from the humidity (:func:`phenofuse.meteo.vpd_kpa`) and a sky
        temperature ``T_a − 20 (1 − c) − 2`` °C (22 °C below the air under a clear sky, 2 °C
        when overcast)."""
        return cls(
            air_temperature_c=air_temperature_c,
            vpd_kpa=vpd_kpa(air_temperature_c, relative_humidity_pct),
            water_stress=water_stress,
            sky_temperature_c=air_temperature_c - 20.0 * (1 - cloudiness) - 2.0,
            soil_moisture=soil_moisture,
        )


def _leaf_material(scene: sc.Scene, face: np.ndarray, uv: np.ndarray, base_mat: np.ndarray):
    """Procedural leaf tissue: senescent tip, lesions; returns (material, damaged flag)."""
    leaf = scene.face_object[face]
    s_, w_ = uv[:, 0], uv[:, 1]
    senescent = s_ > 1.0 - scene.leaf_senescent[leaf]
    lesion = np.zeros(len(leaf), bool)
    n_used = np.isfinite(scene.leaf_spots[..., 0]).sum(1)  # spots fill the first slots
    sel = np.flatnonzero(n_used[leaf] > 0)
    if sel.size:
        k = int(n_used.max())
        lf = leaf[sel]
        spots = scene.leaf_spots[lf, :k]  # (n, k, 4)
        L = scene.leaf_length[lf][:, None]
        W = scene.leaf_width[lf][:, None]
        with np.errstate(invalid="ignore"):
            da = (s_[sel, None] - spots[..., 0]) * L / spots[..., 2]
            db = (w_[sel, None] - spots[..., 1]) * 0.5 * W / spots[..., 3]
            d2 = da**2 + db**2
        lesion[sel] = np.any(d2 < 1.0, axis=1)  # NaN (unused slot) compares False
    mat = np.where(senescent, sc.M_SENESCENT, base_mat)
    mat = np.where(lesion, sc.M_LESION, mat)
    return mat, senescent | lesion


def camera_rays(cam: PinholeCamera, distort: bool) -> np.ndarray:
    """Unit viewing directions (H*W, 3) float32 of every pixel centre, rig frame, row-major.

    Same geometry as :meth:`phenofuse.geometry.PinholeCamera.rays` of
    :meth:`~phenofuse.geometry.PinholeCamera.pixel_grid` (lens distortion through OpenCV
    when ``distort``), evaluated separably in float32 for the distortion-free case.
    """
    if distort and cam.has_distortion:
        return cam.rays(cam.pixel_grid(), undistort=True).astype(np.float32)
    H, W = cam.height, cam.width
    K = cam.K
    a = ((np.arange(W) - K[0, 2]) / K[0, 0]).astype(np.float32)[None, :]
    b = ((np.arange(H) - K[1, 2]) / K[1, 1]).astype(np.float32)[:, None]
    inv = 1.0 / np.sqrt(a * a + b * b + np.float32(1.0))  # (H, W)
    R = cam.R.astype(np.float32)
    out = np.empty((H, W, 3), np.float32)
    for k in range(3):
        np.multiply(R[k, 0] * a + R[k, 1] * b + R[k, 2], inv, out=out[..., k])
    return out.reshape(-1, 3)


def face_uv_table(scene: sc.Scene) -> np.ndarray:
    """(F, 3, 2) float32 per face: uv of its vertex 0 and the uv edges to vertices 1 and 2.

    ``uv = t[0] + u t[1] + v t[2]`` at barycentric (u, v): the same interpolation as
    ``(1 - u - v) uv0 + u uv1 + v uv2``, from one row gather per hit.
    """
    tri = scene.vertex_uv[scene.faces]
    return np.stack([tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]], 1).astype(np.float32)


def _material_tables(cl: ChannelLight, canopy_scattering: float) -> tuple[np.ndarray, ...]:
    """Per-material, per-channel coefficients (M, C) of the shading formula divided by E_glob.

    ``rho_eff = tex (A cpos + Cd Vp + E (1 - V)) + B cneg + D Vm + F (1 - V)`` with
    ``Vp = V (1 + n_up) / 2``, ``Vm = V (1 - n_up) / 2`` (module docstring).
    """
    eg = np.where(cl.e_glob > 0, cl.e_glob, 1.0)
    amb = canopy_scattering * cl.omega * cl.e_glob / eg
    A = cl.rho_dir * cl.e_dir / eg
    B = cl.tau_dir * cl.e_dir / eg
    Cd = cl.rho_dif * cl.e_dif / eg
    D = cl.tau_dif * cl.e_dif / eg
    E = cl.rho_dif * amb
    F = cl.tau_dif * amb
    return tuple(x.astype(np.float32) for x in (A, B, Cd, D, E, F))


def render_camera(
    cam: PinholeCamera,
    scene: sc.Scene,
    tracer: Tracer,
    positions: np.ndarray,
    normals: np.ndarray,
    sky: SkyVolume,
    light: Light,
    sun_rig: np.ndarray,
    weights: np.ndarray,
    thermal: ThermalInputs,
    canopy_scattering: float,
    distort: bool,
    leaf_temp_noise: np.ndarray,
    face_uv: np.ndarray | None = None,
    pool: Executor | None = None,
) -> CameraRender:
    """Render one camera: exact first hits, shadow rays, shading and organ temperatures.

    Parameters
    ----------
    cam
        The camera (rig frame).
    scene
        Scene tables (organs, materials, leaf coordinates, optics).
    tracer
        Embree scene of ``positions`` (the vertices at this camera's trigger time).
    positions
        (V, 3) vertex positions the tracer was built from (m).
    normals
        (F, 3) unit face normals of ``positions``.
    sky
        Sky-visibility volume.
    light
        Sun and sky spectra.
    sun_rig
        Unit vector towards the sun (rig frame).
    weights
        (C, L) spectral channel weights of the camera.
    thermal
        Inputs of the organ temperature model.
    canopy_scattering
        ``LightParams.canopy_scattering``.
    distort
        Cast rays through the lens distortion of the camera.
    leaf_temp_noise
        (NL,) per-leaf temperature offsets (K).
    face_uv
        :func:`face_uv_table` of the scene (computed when None).
    pool
        Executor the ray queries are split over (never the one running this call).

    Returns
    -------
    CameraRender
        Noise-free truth rasters (H x W).
    """
    H, W = cam.height, cam.width
    f32 = np.float32
    dirs = camera_rays(cam, distort)
    C = cam.C.astype(f32)
    face, t, bu, bv = tracer.intersect(C, dirs, pool)
    hit = face >= 0
    all_hit = bool(hit.all())
    n = len(face)
    if not all_hit:
        t = np.where(hit, t, f32(0.0))
    f = face if all_hit else np.where(hit, face, 0)
    pts = dirs * t[:, None]
    pts += C
    nrm = normals[f]
    nrm *= np.where(np.einsum("ij,ij->i", nrm, dirs) > 0, f32(-1.0), f32(1.0))[:, None]
    sun = sun_rig.astype(f32)
    cos_i = nrm @ sun
    lit = np.zeros(n, bool)
    if sun_rig[2] < 0:  # sun above the horizon
        side = np.where(cos_i >= 0, f32(2e-4), f32(-2e-4))
        origin = nrm * side[:, None]
        origin += pts
        if all_hit:
            lit = ~tracer.occluded(origin, sun, pool)
        else:
            sel = np.flatnonzero(hit)
            lit[sel] = ~tracer.occluded(origin[sel], sun, pool)
    # sky visibility sampled one volume cell off the surface, on the viewed side
    probe = nrm * f32(sky.hstep + 0.005)
    probe += pts
    V = sky(probe).astype(f32)
    del probe
    if not all_hit:
        V[~hit] = 0.0
    organ = scene.face_organ[f]
    mat = scene.face_material[f].astype(np.intp)
    labels = organ.copy()
    is_leaf = organ == sc.LEAF
    is_target = organ == TARGET
    if not all_hit:
        is_leaf &= hit
        is_target &= hit
    if face_uv is None:
        face_uv = face_uv_table(scene)

    def uv_at(idx):  # leaf / target coordinates (k, 2) of the hits idx
        fu = face_uv[f[idx]]  # (k, 3, 2): uv of vertex 0, then edges to vertices 1, 2
        out = fu[:, 1] * bu[idx, None]
        out += fu[:, 2] * bv[idx, None]
        out += fu[:, 0]
        return out

    li = np.flatnonzero(is_leaf)
    leaf_tex = None
    if li.size:
        leaf_uv = uv_at(li)
        m2, dmg = _leaf_material(scene, f[li], leaf_uv, mat[li])
        leaf_tex = scene.leaf_texture(scene.face_object[f[li]], leaf_uv)
        mat[li] = m2
        labels[li[dmg]] = sc.DAMAGED
    target_temp = None
    ti = np.flatnonzero(is_target)
    if ti.size and scene.texture is not None:
        tm, target_temp = scene.texture.lookup(uv_at(ti))
        mat[ti] = tm
    cl = channel_light(weights, light, scene)
    A, B, Cd, D, E, F = _material_tables(cl, canopy_scattering)
    n_up = -nrm[:, 2]
    litf = lit.astype(f32)
    cpos = np.maximum(cos_i, 0) * litf
    cneg = np.maximum(-cos_i, 0) * litf
    vp = V * (1 + n_up) * f32(0.5)
    vm = V * (1 - n_up) * f32(0.5)
    occ = 1 - V
    tex = np.ones(n, f32)
    si = np.flatnonzero(organ == sc.SOIL) if all_hit else np.flatnonzero(hit & (organ == sc.SOIL))
    if si.size:
        tex[si] = scene.soil_texture(pts[si, 0], pts[si, 1])
    if leaf_tex is not None:
        tex[li] = leaf_tex
    nch = len(weights)
    refl = np.empty((n, nch), f32)
    # (6, C, M): 1-D takes from tiny contiguous per-channel tables
    T = np.ascontiguousarray(np.stack([A, B, Cd, D, E, F]).transpose(0, 2, 1))
    r = np.empty(n, f32)
    tmp = np.empty(n, f32)
    for c in range(nch):
        np.take(T[0, c], mat, out=r)
        r *= cpos
        for k, term in ((2, vp), (4, occ)):
            np.take(T[k, c], mat, out=tmp)
            tmp *= term
            r += tmp
        r *= tex
        for k, term in ((1, cneg), (3, vm), (5, occ)):
            np.take(T[k, c], mat, out=tmp)
            tmp *= term
            r += tmp
        refl[:, c] = r
    if not all_hit:
        refl[~hit] = 0.0

    # broadband absorbed short-wave (W m-2) for the temperature model (350-1000 nm scaled
    # to the full solar spectrum by 1/0.62)
    dni_tot = np.trapezoid(light.direct_normal, dx=1.0) / 0.62
    dif_tot = np.trapezoid(light.diffuse, dx=1.0) / 0.62
    absorb = _ABSORPTANCE[organ]
    i_abs = absorb * (f32(dni_tot) * np.abs(cos_i) * litf + f32(dif_tot) * V)
    obj = scene.face_object[f]
    temp = _temperature(organ, labels, i_abs, thermal, leaf_temp_noise, obj)
    if target_temp is not None:
        temp[ti] = target_temp
    emis = _EMISSIVITY[organ]

    ear_id = np.where((organ == sc.EAR) & (obj >= 0), obj, np.int32(-1))  # awns: no instance
    depth = t * (dirs @ cam.R[:, 2].astype(f32))
    zen = np.degrees(np.arccos(np.minimum(np.abs(nrm[:, 2]), f32(1.0))))
    if not all_hit:
        miss = ~hit
        ear_id[miss] = -1
        depth[miss] = np.nan
        labels[miss] = 0
        lit[miss] = False
        pts[miss] = dirs[miss] * np.inf  # no surface: the original "infinite" point
    shape = (H, W)
    bary = np.empty((n, 2), f32)
    bary[:, 0], bary[:, 1] = bu, bv
    return CameraRender(
        reflectance=refl.reshape(H, W, nch),
        depth=depth.reshape(shape),
        labels=labels.reshape(shape),
        sunlit=(lit & (cos_i >= 0)).reshape(shape),
        temperature=temp.reshape(shape),
        emissivity=emis.reshape(shape),
        sky_view=V.reshape(shape),
        ear_id=ear_id.reshape(shape).astype(np.int32, copy=False),
        face=face.reshape(shape),
        bary=bary.reshape(H, W, 2),
        normal_zenith_deg=zen.reshape(shape).astype(f32, copy=False),
        points=pts.reshape(H, W, 3),
    )


#: per organ code (SOIL, STEM, LEAF, EAR, DAMAGED, TARGET): broadband short-wave absorptance
_ABSORPTANCE = np.array([0.8, 0.5, 0.5, 0.6, 0.5, 0.0], np.float32)
#: per organ code: thermal emissivity
_EMISSIVITY = np.array([0.95, 0.98, 0.98, 0.97, 0.98, 0.98], np.float32)


def _temperature(organ, labels, i_abs, th: ThermalInputs, leaf_noise, obj) -> np.ndarray:
    """Surface temperature (°C): air temperature plus a linear energy-balance offset.

    Leaves and stems: ``ΔT = 4 K/kW m-2 · I_abs · (1 + 2 s) − 1.2 K/kPa · (1 − s) · VPD``
    (s = water stress; damaged tissue transpires as s = 1); ears: 1.5 × the radiative term
    and half the transpiration cooling; soil: ``12 K/kW m-2 · I_abs · (1 − 0.5 moisture)``.
    """
    s = th.water_stress
    # per organ code: K per W m-2 of absorbed short-wave, and the transpiration offset (K)
    gain = np.array(
        [12.0e-3 * (1 - 0.5 * th.soil_moisture), 4.0e-3 * (1 + 2 * s), 4.0e-3 * (1 + 2 * s)]
        + [6.0e-3 * (1 + 2 * s), 4.0e-3 * 3.0, 0.0],
        np.float32,
    )
    offset = np.array(
        [0.0, -1.2 * (1 - s) * th.vpd_kpa, -1.2 * (1 - s) * th.vpd_kpa]
        + [-0.6 * th.vpd_kpa, 0.0, 0.0],
        np.float32,
    )
    # damaged leaf tissue (label DAMAGED, organ LEAF) transpires as s = 1
    code = np.where(labels == sc.DAMAGED, np.uint8(sc.DAMAGED), organ)
    temp = gain[code] * i_abs
    temp += offset[code]
    temp += np.float32(th.air_temperature_c)
    leaf = np.flatnonzero(organ == sc.LEAF)
    if leaf.size:
        noise = np.asarray(leaf_noise, np.float32)
        temp[leaf] += noise[np.clip(obj[leaf], 0, len(noise) - 1)]
    return temp


def apparent_temperature(
    true_c: np.ndarray, emissivity: np.ndarray, env_c: np.ndarray, assumed: float
) -> np.ndarray:
    """Temperature a thermal camera reports (°C), grey-body Stefan-Boltzmann balance.

    ``W = ε T⁴ + (1 − ε) T_env⁴`` is inverted with the camera's assumed emissivity:
    ``T_app = ((W − (1 − ε_cam) T_env⁴) / ε_cam)^¼`` (kelvin).
    """
    T = true_c + 273.15
    Te = env_c + 273.15
    w = emissivity * T**4 + (1 - emissivity) * Te**4
    return (np.clip(w - (1 - assumed) * Te**4, 1.0, None) / assumed) ** 0.25 - 273.15
