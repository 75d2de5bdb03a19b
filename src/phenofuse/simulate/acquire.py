"""One capture: every camera of the rig rendered at its trigger time, plus the sensor model.

Sensor model (the radiometric convention the BRF stage inverts, docs/methods/radiometry.md#brf)::

    E_band = ∫ E(λ) dλ over [band − width/2, band + width/2]   (true ILS spectrum)
    Hlens  = g_vig · ρ_eff · E_band · t / π                     (J m-2)
    DN     = Σ c_k Hlens^k                                       (rig.toml coefficients)

then shot noise (Poisson in electrons, ``full_well_e`` at full scale), read noise
(Gaussian, DN), rounding and saturation at ``2^bit_depth − 1``.  RGB channels use the
Gaussian sensitivities of :mod:`phenofuse.simulate.spectra` in place of the rectangular
filter: ``E_c = ∫ E(λ) S_c(λ) dλ``.  Exposure times come from an auto-exposure that puts
the 99.5th percentile of the noise-free DN at ``target_dn_fraction`` of full scale.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import cv2
import numpy as np

from phenofuse.config import CameraConfig, RigConfig
from phenofuse.geometry import PinholeCamera
from phenofuse.simulate import scene as sc
from phenofuse.simulate.light import Light, sun_vector_rig
from phenofuse.simulate.params import LightParams, SensorParams
from phenofuse.simulate.render import (
    CameraRender,
    ThermalInputs,
    Tracer,
    apparent_temperature,
    face_uv_table,
    render_camera,
    sky_volume,
    swept_frustum_faces,
)
from phenofuse.simulate.rig import group_of
from phenofuse.simulate.spectra import WAVELENGTHS, band_integral, channel_weights


def camera_weights(cam: CameraConfig) -> np.ndarray:
    """Spectral channel weights (C, L) of a camera (thermal: flat weights over the optical
    range; its image itself comes from the temperature model)."""
    if cam.kind == "thermal":
        return np.ones((1, len(WAVELENGTHS)))
    return channel_weights(cam.kind, cam.band_nm, cam.bandwidth_nm)


def band_irradiance(cam: CameraConfig, spectrum: np.ndarray) -> np.ndarray:
    """Band irradiance E_band (W m-2) per channel of a camera from a spectrum (W m-2 nm-1).

    Mono cameras: the exact integral over the ideal rectangular band
    (docs/methods/radiometry.md#band-irradiance);
    RGB: ``∫ E S_c dλ`` with the Gaussian sensitivities.
    """
    if cam.kind == "mono":
        lo, hi = cam.band_nm - cam.bandwidth_nm / 2, cam.band_nm + cam.bandwidth_nm / 2
        return np.atleast_1d(band_integral(WAVELENGTHS, spectrum, lo, hi))
    return camera_weights(cam) @ spectrum


def response(h: np.ndarray, coefficients: list[float]) -> np.ndarray:
    """DN = Σ c_k H^k (k = 1..n) of the camera response (float64, Horner's scheme)."""
    h = np.asarray(h, dtype=np.float64)
    out = np.multiply(h, coefficients[-1])
    for c in reversed(coefficients[:-1]):
        out += c
        out *= h
    return out


def vignetting_gain(width: int, height: int, strength: float) -> np.ndarray:
    """Radial gain ``1 − v (r / r_corner)²`` (H, W)."""
    if strength <= 0:
        return np.ones((height, width))
    yy, xx = np.mgrid[0:height, 0:width]
    r2 = ((xx - (width - 1) / 2) ** 2 + (yy - (height - 1) / 2) ** 2) / (
        ((width - 1) / 2) ** 2 + ((height - 1) / 2) ** 2
    )
    return 1.0 - strength * r2


def auto_exposure(refl: np.ndarray, e_band: np.ndarray, cam: CameraConfig, target: float) -> float:
    """Exposure (s) putting the 99.5th percentile of the ideal DN at ``target`` × full scale."""
    c1 = cam.response_coefficients[0]
    hp = float(np.percentile((refl * e_band.astype(refl.dtype)).reshape(-1), 99.5)) / np.pi
    if hp <= 0:
        return 0.01
    t = target * cam.max_dn / (c1 * hp)
    return float(np.clip(round(t, 6), 2e-5, 0.5))


def digitise(
    refl: np.ndarray,
    e_band: np.ndarray,
    exposure_s: float,
    cam: CameraConfig,
    params: SensorParams,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """Sensor model: (H, W, C) effective reflectance -> uint16 DN and the noise-free DN.

    Returns
    -------
    dn : (H, W) or (H, W, 3) uint16
    ideal : same shape, float64 noise-free and unquantised DN (before saturation)
    """
    h = refl.astype(np.float64) * (np.asarray(e_band, float) * exposure_s / np.pi)
    if params.vignetting > 0:
        h *= vignetting_gain(cam.width, cam.height, params.vignetting)[..., None]
    ideal = response(h, cam.response_coefficients)
    full = cam.max_dn
    dn = np.maximum(ideal, 0.0)
    if params.noise:
        e_per_dn = params.full_well_e / full
        dn *= e_per_dn
        electrons = rng.poisson(dn)  # shot noise
        np.multiply(electrons, 1.0 / e_per_dn, out=dn)
        del electrons
        noise = rng.standard_normal(dn.shape)  # read noise
        noise *= params.read_noise_dn
        dn += noise
        del noise
    np.round(dn, out=dn)
    np.clip(dn, 0, full, out=dn)
    dn = dn.astype(np.uint16)
    if refl.shape[-1] == 1:
        return dn[..., 0], ideal[..., 0]
    return dn, ideal


@dataclass
class CaptureResult:
    """Everything one rendered capture produced.

    Attributes
    ----------
    images : dict sensor -> uint16 DN image (thermal: float32 °C)
    exposures : dict sensor -> exposure time (s), None for thermal
    renders : dict sensor -> :class:`~phenofuse.simulate.render.CameraRender` (truth)
    times : dict sensor -> trigger time offset (s)
    e_band : dict sensor -> true band irradiance per channel (W m-2)
    ideal_dn : dict sensor -> noise-free DN (float64)
    correspondence : dict slave -> (H_m, W_m, 2) float32 slave pixel of each master pixel
    corr_visible : dict slave -> (H_m, W_m) bool, the point is visible in the slave
    light : the :class:`~phenofuse.simulate.light.Light`
    sun_rig : unit vector towards the sun (rig frame)
    thermal : temperature-model inputs
    """

    images: dict
    exposures: dict
    renders: dict
    times: dict
    e_band: dict
    ideal_dn: dict
    correspondence: dict
    corr_visible: dict
    light: Light
    sun_rig: np.ndarray
    thermal: ThermalInputs
    scene: sc.Scene = field(repr=False)
    rig: RigConfig = field(repr=False)


def _workers() -> int:
    """Worker threads of a capture: the CPUs this process may use, at most 4."""
    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        n = os.cpu_count() or 1
    return max(1, min(n, 4))


def _pixels(cam: CameraConfig) -> int:
    return cam.width * cam.height * (3 if cam.kind == "rgb" else 1)


def render_rig(
    rig: RigConfig,
    scene: sc.Scene,
    light: Light,
    sensor: SensorParams,
    light_params: LightParams,
    thermal: ThermalInputs,
    heading_deg: float,
    rng: np.random.Generator,
    t0: float = 0.0,
    sensors: list[str] | None = None,
    correspondence: bool = True,
) -> CaptureResult:
    """Render every camera of a rig (or ``sensors``) and apply the sensor model.

    The cameras of a trigger group (RGB pair, multispectral array, thermal) see the scene at
    ``t0 + time_skew_s[group]``; the wind sway moves the leaves between groups.  One Embree
    scene is built per distinct trigger time and shared by the group's cameras and their
    shadow rays; cameras, sensor models and correspondences run on worker threads (Embree
    and numpy release the GIL).  The sensor noise of each camera comes from its own
    generator seeded from ``rng`` in rig order, so the result does not depend on the
    scheduling.
    """
    names = [n for n in rig.cameras if sensors is None or n in sensors]
    cams = {n: PinholeCamera.from_config(n, rig.cameras[n]) for n in names}
    sun = sun_vector_rig(light, heading_deg)
    glob = light.global_horizontal
    groups: dict[float, list[str]] = {}
    times = {}
    for n in names:
        t = t0 + float(sensor.time_skew_s.get(group_of(rig.cameras[n].kind), 0.0))
        times[n] = t
        groups.setdefault(t, []).append(n)
    leaf_noise = rng.normal(0, 0.3, max(len(scene.leaf_length), 1))
    cam_rngs = {
        n: np.random.default_rng(s)
        for n, s in zip(names, rng.integers(0, 2**63, len(names)), strict=True)
    }
    workers = _workers()
    # two pools: capture tasks (which may wait on tasks submitted before them) and the
    # chunks of large Embree queries (which never wait), so no task can starve another
    with ThreadPoolExecutor(workers) as pool, ThreadPoolExecutor(workers) as rays:
        rest_tracer = Tracer(scene.vertices, scene.faces)

        def build(t):
            pos = scene.positions_at(t)
            if pos is scene.vertices:
                tracer = rest_tracer
            else:  # only the faces the group's cameras can see or be shaded by
                group = [cams[n] for n in groups[t]]
                ids = swept_frustum_faces(group, pos, scene.faces, sun, sensor.distortion)
                tracer = Tracer(pos, scene.faces, ids)
            return pos, tracer, scene.face_normals(pos).astype(np.float32)

        # trigger time -> future of (positions, tracer, normals); displaced scenes build
        # while the sky volume and the first cameras render
        geometry = {t: pool.submit(build, t) for t in groups}
        face_uv = face_uv_table(scene)
        sky = sky_volume(rest_tracer, scene, light_params.sky_grid_m, light_params.sky_rays, rays)

        def render(n):
            pos, tracer, normals = geometry[times[n]].result()
            return render_camera(
                cams[n],
                scene,
                tracer,
                pos,
                normals,
                sky,
                light,
                sun,
                camera_weights(rig.cameras[n]),
                thermal,
                light_params.canopy_scattering,
                sensor.distortion,
                leaf_noise,
                face_uv,
                rays,
            )

        order = sorted(names, key=lambda n: -_pixels(rig.cameras[n]))
        rendered = {n: pool.submit(render, n) for n in order}

        # exposures: auto-exposure per camera, the stereo pair shares the first RGB one's
        e_band = {
            n: band_irradiance(rig.cameras[n], glob)
            for n in names
            if rig.cameras[n].kind != "thermal"
        }
        first_rgb = next((n for n in names if rig.cameras[n].kind == "rgb"), None)

        def expose(n):
            cfg = rig.cameras[n]
            if cfg.kind == "thermal":
                return None
            if cfg.kind == "rgb" and n != first_rgb:
                return exposed[first_rgb].result()
            refl = rendered[n].result().reflectance
            return auto_exposure(refl, e_band[n], cfg, sensor.target_dn_fraction)

        exposed = {}
        for n in names:  # rig order: the first RGB camera is submitted before its partner
            exposed[n] = pool.submit(expose, n)

        def develop(n):
            cfg = rig.cameras[n]
            r = rendered[n].result()
            if cfg.kind == "thermal":
                env = (
                    r.sky_view * thermal.sky_temperature_c
                    + (1 - r.sky_view) * thermal.air_temperature_c
                )
                app = apparent_temperature(r.temperature, r.emissivity, env, cfg.emissivity)
                app = app + cam_rngs[n].normal(0, sensor.thermal_netd_k, app.shape)
                return app.astype(np.float32), None
            t_exp = exposed[n].result()
            return digitise(r.reflectance, e_band[n], t_exp, cfg, sensor, cam_rngs[n])

        developed = {n: pool.submit(develop, n) for n in order}

        corr, vis = {}, {}
        master = rig.reference if rig.reference in names else None
        if correspondence and master is not None:
            slaves = [n for n in names if n != master]

            def surface_point(t):
                m = rendered[master].result()
                pos = geometry[t].result()[0]
                f = np.maximum(m.face.ravel(), 0)
                fv = scene.faces[f]
                bu, bv = m.bary[..., 0].reshape(-1, 1), m.bary[..., 1].reshape(-1, 1)
                return (1 - bu - bv) * pos[fv[:, 0]] + bu * pos[fv[:, 1]] + bv * pos[fv[:, 2]]

            points = {t: pool.submit(surface_point, t) for t in {times[n] for n in slaves}}

            def match(n):
                X = points[times[n]].result()
                hit = (rendered[master].result().face >= 0).ravel()
                return _correspond(cams[n], rendered[n].result().depth, X, hit, sensor.distortion)

            matched = {n: pool.submit(match, n) for n in slaves}
            shape = (rig.cameras[master].height, rig.cameras[master].width)
            for n in slaves:
                xy, v = matched[n].result()
                corr[n] = xy.reshape(shape + (2,))
                vis[n] = v.reshape(shape)
        renders: dict[str, CameraRender] = {n: rendered[n].result() for n in names}
        exposures = {n: exposed[n].result() for n in names}
        images, ideal = {}, {}
        for n in names:
            images[n], dn = developed[n].result()
            if dn is not None:
                ideal[n] = dn
    return CaptureResult(
        images=images,
        exposures=exposures,
        renders=renders,
        times=times,
        e_band=e_band,
        ideal_dn=ideal,
        correspondence=corr,
        corr_visible=vis,
        light=light,
        sun_rig=sun,
        thermal=thermal,
        scene=scene,
        rig=rig,
    )


def _correspond(
    cam: PinholeCamera, depth: np.ndarray, X: np.ndarray, hit: np.ndarray, distort: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Slave pixel (N, 2) float32 of master surface points X (N, 3) and their visibility.

    A point is visible when it projects inside the slave image and the slave's own first
    hit at the rounded pixel lies within 5 mm (camera z) of it.
    """
    d = [X[:, k] - np.float32(cam.C[k]) for k in range(3)]
    pc = np.empty((len(X), 3), np.float32)  # camera frame: (X - C) @ R
    for j in range(3):
        R = cam.R[:, j].astype(np.float32)
        pc[:, j] = d[0] * R[0] + d[1] * R[1] + d[2] * R[2]
    xy = np.full((len(X), 2), np.nan, np.float32)
    front = hit & (pc[:, 2] > 1e-9)
    if distort and cam.has_distortion:
        fr = np.flatnonzero(front)
        px, _ = cv2.projectPoints(
            pc[fr].astype(float).reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K, cam.dist
        )
        xy[fr] = px.reshape(-1, 2)
    else:
        K = cam.K
        z = np.where(front, pc[:, 2], np.float32(1.0))
        xy[:, 0] = np.where(front, np.float32(K[0, 0]) * pc[:, 0] / z + np.float32(K[0, 2]), np.nan)
        xy[:, 1] = np.where(front, np.float32(K[1, 1]) * pc[:, 1] / z + np.float32(K[1, 2]), np.nan)
    H, W = depth.shape
    with np.errstate(invalid="ignore"):
        xi = np.round(xy[:, 0])
        yi = np.round(xy[:, 1])
        ii = np.flatnonzero((xi >= 0) & (yi >= 0) & (xi < W) & (yi < H))
    v = np.zeros(len(X), bool)
    zr = depth[yi[ii].astype(np.intp), xi[ii].astype(np.intp)]
    v[ii] = np.abs(zr - pc[ii, 2]) < 0.005
    return xy, v


def scene_extent(
    rig: RigConfig, camera_height: float, margin: float
) -> tuple[float, float, float, float]:
    """(x0, x1, y0, y1) of the soil patch seen by every camera, plus a margin (m)."""
    xs, ys = [], []
    for name, cfg in rig.cameras.items():
        cam = PinholeCamera.from_config(name, cfg)
        corners = np.array(
            [[0, 0], [cam.width - 1, 0], [0, cam.height - 1], [cam.width - 1, cam.height - 1]],
            float,
        )
        d = cam.rays(corners, undistort=False)
        t = (camera_height - cam.C[2]) / d[:, 2]
        p = cam.C + d * t[:, None]
        xs += list(p[:, 0])
        ys += list(p[:, 1])
    return (min(xs) - margin, max(xs) + margin, min(ys) - margin, max(ys) + margin)
