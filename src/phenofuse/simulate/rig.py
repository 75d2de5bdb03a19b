"""The thesis rig (docs/methods/README.md#the-thesis-rig) as a ``rig.toml`` table, optionally
at reduced resolution.

Layout (mm, master frame, x right, y down the image): the six multispectral cameras form a
3 x 2 grid 35 mm apart with the master ms800 at the origin; the RGB pair sits 70 mm below
it (baseline 50 mm, parallel optical axes); the thermal camera sits to the right.  The
multispectral and thermal cameras carry small mechanical rotations (< 0.5°) so that
registration has something to do.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from phenofuse.config import RigConfig

#: (kind, width, height, bit depth, hfov, vfov, band, bandwidth, position mm, rotation deg)
THESIS_CAMERAS = {
    "rgb_left": (
        "rgb",
        2560,
        2048,
        12,
        44.3,
        33.6,
        None,
        None,
        (-25.0, 70.0, 0.0),
        (0.0, 0.0, 0.0),
    ),
    "rgb_right": (
        "rgb",
        2560,
        2048,
        12,
        44.3,
        33.6,
        None,
        None,
        (25.0, 70.0, 0.0),
        (0.0, 0.0, 0.0),
    ),
    "ms490": (
        "mono",
        1280,
        1024,
        10,
        38.26,
        30.97,
        490.0,
        10.0,
        (-35.0, -35.0, 0.0),
        (0.25, -0.2, 0.3),
    ),
    "ms550": (
        "mono",
        1280,
        1024,
        10,
        38.26,
        30.97,
        550.0,
        10.0,
        (0.0, -35.0, 0.0),
        (-0.15, 0.2, -0.2),
    ),
    "ms680": (
        "mono",
        1280,
        1024,
        10,
        38.26,
        30.97,
        680.0,
        10.0,
        (35.0, -35.0, 0.0),
        (0.2, 0.1, 0.15),
    ),
    "ms720": (
        "mono",
        1280,
        1024,
        10,
        38.26,
        30.97,
        720.0,
        10.0,
        (-35.0, 0.0, 0.0),
        (-0.2, -0.25, 0.1),
    ),
    "ms800": ("mono", 1280, 1024, 10, 38.26, 30.97, 800.0, 10.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
    "ms900": (
        "mono",
        1280,
        1024,
        10,
        38.26,
        30.97,
        900.0,
        20.0,
        (35.0, 0.0, 0.0),
        (0.15, 0.2, -0.25),
    ),
    "thermal": (
        "thermal",
        640,
        480,
        None,
        33.0,
        25.0,
        None,
        None,
        (80.0, -20.0, 0.0),
        (0.4, -0.3, 0.5),
    ),
}

#: Linear response c_1 (DN per J m-2) per kind: mid-range DN at typical exposures
#: (multispectral ~5-10 ms, RGB ~1-2 ms in full sun).
RESPONSE_C1 = {"mono": 52000.0, "rgb": 300000.0}


@lru_cache(maxsize=1)
def rgb_channel_gains() -> tuple[float, float, float]:
    """White-target response of the simulated RGB channels (R, G, B; G = 1).

    What a user measures with a grey card: the channel weights of
    :func:`~phenofuse.simulate.spectra.channel_weights` integrated over the clear-sky
    global irradiance at a 30° sun zenith (day 160, 160 m). The simulated campaigns write
    it into ``rig.toml`` (``channel_gains``) so that Excess Red is computed on relative
    reflectance, as in the thesis.
    """
    from phenofuse.simulate.light import clear_sky_spectra
    from phenofuse.simulate.spectra import channel_weights

    zenith = 30.0
    dni, dhi = clear_sky_spectra(zenith, 160, 160.0, 0.12, 1.8, 0.31)
    e = dni * np.cos(np.radians(zenith)) + dhi
    g = channel_weights("rgb") @ e
    return tuple(round(float(v / g[1]), 4) for v in g)  # type: ignore[return-value]


def thesis_rig_dict(
    scale: float = 1.0,
    distortion_k1: float = 0.0,
    response_model: str = "linear",
    polynomial_c2_ratio: float = -0.15,
    sensors: list[str] | None = None,
    rgb_scale: float | None = None,
) -> dict:
    """``rig.toml`` content of the thesis rig.

    Parameters
    ----------
    scale
        Resolution scale: width, height, fx, fy, cx, cy are multiplied by it.
    rgb_scale
        Resolution scale of the RGB cameras alone; None = ``scale``.
    distortion_k1
        Radial k1 of every camera (0 = no distortion).
    response_model
        ``"linear"`` (c_1 only) or ``"polynomial"`` (c_1, c_2 with c_2 < 0: compressive).
    polynomial_c2_ratio
        c_2 = ratio · c_1 / H_sat, H_sat = full scale / c_1.
    sensors
        Subset of sensor names (default: all nine).
    """
    cams = {}
    for name, (kind, w, h, bits, hfov, vfov, band, bw, pos, rot) in THESIS_CAMERAS.items():
        if sensors is not None and name not in sensors:
            continue
        k = rgb_scale if kind == "rgb" and rgb_scale is not None else scale
        W = max(int(round(w * k)), 8)
        Hh = max(int(round(h * k)), 8)
        sx, sy = W / w, Hh / h
        fx = w / 2 / np.tan(np.radians(hfov) / 2) * sx
        fy = h / 2 / np.tan(np.radians(vfov) / 2) * sy
        cam = {
            "kind": kind,
            "width": W,
            "height": Hh,
            "fx": round(float(fx), 4),
            "fy": round(float(fy), 4),
            "cx": (W - 1) / 2.0,
            "cy": (Hh - 1) / 2.0,
            "distortion": [float(distortion_k1), 0.0, 0.0, 0.0, 0.0],
            "hfov_deg": hfov,
            "vfov_deg": vfov,
            "position_mm": list(pos),
            "rotation_deg": list(rot),
        }
        if bits is not None:
            cam["bit_depth"] = bits
            c1 = RESPONSE_C1[kind]
            cam["response_model"] = response_model
            if response_model == "polynomial":
                h_sat = (2**bits - 1) / c1
                cam["response_coefficients"] = [c1, polynomial_c2_ratio * c1 / h_sat]
            else:
                cam["response_coefficients"] = [c1]
        if band is not None:
            cam["band_nm"] = band
            cam["bandwidth_nm"] = bw
        if kind == "thermal":
            cam["emissivity"] = 0.98
        if kind == "rgb":
            cam["channel_gains"] = list(rgb_channel_gains())
        cams[name] = cam
    rig = {"master": "ms800", "cameras": cams, "ils": {"range_nm": [350.0, 1000.0]}}
    if "rgb_left" in cams and "rgb_right" in cams:
        rig["stereo"] = {"left": "rgb_left", "right": "rgb_right"}
    return rig


def thesis_rig(scale: float = 1.0, **kwargs) -> RigConfig:
    """The thesis rig as a validated :class:`~phenofuse.config.RigConfig`."""
    return RigConfig.model_validate(thesis_rig_dict(scale, **kwargs))


def group_of(kind: str) -> str:
    """Trigger group of a camera kind: 'rgb', 'ms' or 'thermal'."""
    return {"rgb": "rgb", "mono": "ms", "thermal": "thermal"}[kind]
