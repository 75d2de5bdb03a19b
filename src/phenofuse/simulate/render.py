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

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import map_coordinates

from phenofuse.geometry import PinholeCamera
from phenofuse.simulate import scene as sc
from phenofuse.simulate.light import Light

TARGET = 5  # organ code of flat textured targets (panel, chessboard, disk plate)
_THREADS = 2
_CHUNK = 262144


class Tracer:
    """Embree scene of a triangle mesh with threaded first-hit and occlusion queries.

    Parameters
    ----------
    vertices
        (V, 3) float vertex positions (m).
    faces
        (F, 3) int triangle indices.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        self._scene = rtcore_scene.EmbreeScene()
        TriangleMesh(
            self._scene,
            np.ascontiguousarray(vertices, np.float32),
            np.ascontiguousarray(faces, np.int32),
        )
        self._scene.run(np.zeros((1, 3), np.float32), np.array([[0, 0, 1]], np.float32))  # commit

    def _chunks(self, n: int):
        return [(i, min(i + _CHUNK, n)) for i in range(0, n, _CHUNK)]

    def intersect(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, ...]:
        """First hits of rays: (face id or -1, distance t, barycentric u, barycentric v)."""
        o = np.ascontiguousarray(np.broadcast_to(origins, directions.shape), np.float32)
        d = np.ascontiguousarray(directions, np.float32)
        n = len(d)
        prim = np.empty(n, np.int32)
        tfar = np.empty(n, np.float32)
        u = np.empty(n, np.float32)
        v = np.empty(n, np.float32)

        def job(span):
            a, b = span
            r = self._scene.run(o[a:b], d[a:b], output=1)
            prim[a:b], tfar[a:b], u[a:b], v[a:b] = r["primID"], r["tfar"], r["u"], r["v"]

        with ThreadPoolExecutor(_THREADS) as ex:
            list(ex.map(job, self._chunks(n)))
        return prim, tfar, u, v

    def occluded(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """True where a ray hits anything (shadow / visibility test)."""
        o = np.ascontiguousarray(origins, np.float32)
        d = np.ascontiguousarray(np.broadcast_to(directions, o.shape), np.float32)
        n = len(o)
        out = np.empty(n, bool)

        def job(span):
            a, b = span
            out[a:b] = self._scene.run(o[a:b], d[a:b], query="OCCLUDED") != -1

        with ThreadPoolExecutor(_THREADS) as ex:
            list(ex.map(job, self._chunks(n)))
        return out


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


def sky_volume(tracer: Tracer, scene: sc.Scene, step: float, rays: int) -> SkyVolume:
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
    occ = tracer.occluded(np.repeat(pts, rays, 0), np.tile(dirs, (len(pts), 1)))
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
    sunlit: np.ndarray  # (H, W) bool direct sun reaches the point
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
) -> CameraRender:
    """Render one camera: exact first hits, shadow rays, shading and organ temperatures."""
    H, W = cam.height, cam.width
    pix = cam.pixel_grid()
    dirs = cam.rays(pix, undistort=distort).astype(np.float32)
    face, t, bu, bv = tracer.intersect(cam.C.astype(np.float32)[None, :], dirs)
    hit = face >= 0
    n = len(face)
    f = np.where(hit, face, 0)
    pts = cam.C[None, :] + dirs * t[:, None]
    nrm = normals[f].copy()
    flip = np.sum(nrm * dirs, 1) > 0
    nrm[flip] *= -1
    cos_i = nrm @ sun_rig
    sun_up = sun_rig[2] < 0
    lit = np.zeros(n, bool)
    if sun_up:
        side = np.where(cos_i >= 0, 1.0, -1.0)[:, None]
        origin = pts + side * nrm * 2e-4
        sel = np.flatnonzero(hit)
        lit[sel] = ~tracer.occluded(origin[sel], sun_rig.astype(np.float32)[None, :])
    # sky visibility sampled one volume cell off the surface, on the viewed side
    V = np.where(hit, sky(pts + nrm * (sky.hstep + 0.005)), 0.0)
    organ = scene.face_organ[f]
    mat = scene.face_material[f].astype(np.int64)
    fv = scene.faces[f]
    uv = (
        (1 - bu - bv)[:, None] * scene.vertex_uv[fv[:, 0]]
        + bu[:, None] * scene.vertex_uv[fv[:, 1]]
        + bv[:, None] * scene.vertex_uv[fv[:, 2]]
    )
    labels = organ.copy()
    is_leaf = hit & (organ == sc.LEAF)
    if np.any(is_leaf):
        m2, dmg = _leaf_material(scene, f[is_leaf], uv[is_leaf], mat[is_leaf])
        mat[is_leaf] = m2
        labels[np.flatnonzero(is_leaf)[dmg]] = sc.DAMAGED
    target_temp = None
    is_target = hit & (organ == TARGET)
    if np.any(is_target) and scene.texture is not None:
        tm, target_temp = scene.texture.lookup(uv[is_target])
        mat[is_target] = tm
    cl = channel_light(weights, light, scene)
    n_up = -nrm[:, 2]
    cpos = np.clip(cos_i, 0, None) * lit
    cneg = np.clip(-cos_i, 0, None) * lit
    tex = np.ones(n)
    is_soil = hit & (organ == sc.SOIL)
    tex[is_soil] = scene.soil_texture(pts[is_soil, 0], pts[is_soil, 1])
    rho_d, rho_s = cl.rho_dir[mat] * tex[:, None], cl.rho_dif[mat] * tex[:, None]
    tau_d, tau_s = cl.tau_dir[mat], cl.tau_dif[mat]
    e_amb = canopy_scattering * (1 - V)[:, None] * cl.omega[None, :] * cl.e_glob[None, :]
    rad = (
        rho_d * cl.e_dir * cpos[:, None]
        + tau_d * cl.e_dir * cneg[:, None]
        + rho_s * cl.e_dif * (V * (1 + n_up) / 2)[:, None]
        + tau_s * cl.e_dif * (V * (1 - n_up) / 2)[:, None]
        + (rho_s + tau_s) * e_amb
    )
    refl = np.where(hit[:, None], rad / np.where(cl.e_glob > 0, cl.e_glob, 1.0), 0.0)

    # broadband absorbed short-wave (W m-2) for the temperature model (350-1000 nm scaled
    # to the full solar spectrum by 1/0.62)
    mu = max(np.cos(np.radians(light.sun_zenith_deg)), 0.0)
    dni_tot = np.trapezoid(light.direct_normal, dx=1.0) / 0.62
    dif_tot = np.trapezoid(light.diffuse, dx=1.0) / 0.62
    absorb = np.select([organ == sc.SOIL, organ == sc.EAR, organ == TARGET], [0.8, 0.6, 0.0], 0.5)
    i_abs = absorb * (dni_tot * np.abs(cos_i) * lit + dif_tot * V)
    temp = _temperature(organ, labels, i_abs, thermal, leaf_temp_noise, scene.face_object[f])
    if target_temp is not None:
        temp[is_target] = target_temp
    emis = np.select([organ == sc.SOIL, organ == sc.EAR], [0.95, 0.97], 0.98).astype(np.float32)
    del mu

    ear_id = np.where(hit & (organ == sc.EAR), scene.face_object[f], -1)
    depth = np.where(hit, t * (dirs @ cam.R[:, 2].astype(np.float32)), np.nan)
    zen = np.degrees(np.arccos(np.clip(np.abs(nrm[:, 2]), 0, 1)))
    shape = (H, W)
    return CameraRender(
        reflectance=refl.reshape(H, W, -1).astype(np.float32),
        depth=depth.reshape(shape).astype(np.float32),
        labels=np.where(hit, labels, 0).reshape(shape).astype(np.uint8),
        sunlit=(lit & hit).reshape(shape),
        temperature=temp.reshape(shape).astype(np.float32),
        emissivity=emis.reshape(shape),
        sky_view=V.reshape(shape).astype(np.float32),
        ear_id=ear_id.reshape(shape).astype(np.int32),
        face=np.where(hit, face, -1).reshape(shape).astype(np.int32),
        bary=np.stack([bu, bv], 1).reshape(H, W, 2).astype(np.float32),
        normal_zenith_deg=zen.reshape(shape).astype(np.float32),
        points=pts.reshape(H, W, 3).astype(np.float32),
    )


def _temperature(organ, labels, i_abs, th: ThermalInputs, leaf_noise, obj) -> np.ndarray:
    """Surface temperature (°C): air temperature plus a linear energy-balance offset.

    Leaves and stems: ``ΔT = 4 K/kW m-2 · I_abs · (1 + 2 s) − 1.2 K/kPa · (1 − s) · VPD``
    (s = water stress; damaged tissue transpires as s = 1); ears: 1.5 × the radiative term
    and half the transpiration cooling; soil: ``12 K/kW m-2 · I_abs · (1 − 0.5 moisture)``.
    """
    s = np.where(labels == sc.DAMAGED, 1.0, th.water_stress)
    leafy = th.air_temperature_c + 4.0e-3 * i_abs * (1 + 2 * s) - 1.2 * (1 - s) * th.vpd_kpa
    ear = th.air_temperature_c + 6.0e-3 * i_abs * (1 + 2 * th.water_stress) - 0.6 * th.vpd_kpa
    soil = th.air_temperature_c + 12.0e-3 * i_abs * (1 - 0.5 * th.soil_moisture)
    noise = np.where(organ == sc.LEAF, leaf_noise[np.clip(obj, 0, len(leaf_noise) - 1)], 0.0)
    return np.select(
        [organ == sc.SOIL, organ == sc.EAR, organ == TARGET],
        [soil, ear, th.air_temperature_c],
        leafy + noise,
    )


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
