"""Benchmark: BRF maps + organ masks for one 1280 x 1024 six-band capture, and their
accuracy on the phenofuse simulator.

Speed: seconds per capture for each step (median of repeats) and the ratio against a
baseline run in the same process (sorting one 1280 x 1024 float32 image, a fixed memory-bound
workload), so numbers compare across machines. Target (issue #6): BRF + masks <= 0.3 s on
2 cores.

Accuracy (``--accuracy``): simulated dates (BBCH 32-85, clear to overcast, with and without
fungicide), each with its own ILS miscalibration, start / end panel captures and one canopy
capture rendered by a rig whose multispectral cameras share the master's pose (no
registration error); prints per capture the panel dark-grey error, the worst per-band error
of the leaf / soil median BRF after the date correction, plant IoU, sunny/shady accuracy
and damage F1 (see ``docs/radiometry.md``). About 10 s per date on 2 cores at quarter
resolution.

Run: ``.venv/bin/python benchmarks/radiometry.py [--repeats 7] [--json out.json]
[--accuracy] [--resolution 0.25]``
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import time

import cv2
import numpy as np

from phenofuse.calibrate.response import ResponseCurve
from phenofuse.io.spectra import Spectrum
from phenofuse.radiometry import BandSpec, ils_band_irradiance, reflectance
from phenofuse.segment.organs import organ_masks

BANDS_NM = (490.0, 550.0, 680.0, 720.0, 800.0, 900.0)
LEAF = np.array([0.04, 0.10, 0.04, 0.30, 0.46, 0.47], np.float32)
SOIL = np.array([0.09, 0.12, 0.16, 0.19, 0.24, 0.26], np.float32)
TARGET_S = 0.3


def synthetic_capture(model: str, seed: int = 0, shape=(1024, 1280)):
    """DN images of a canopy (leaves over soil, sun flecks) and what BRF needs."""
    rng = np.random.default_rng(seed)
    h, w = shape
    leaf = np.zeros(shape, np.uint8)
    for _ in range(400):
        c = (int(rng.uniform(0, w)), int(rng.uniform(0, h)))
        axes = (int(rng.uniform(30, 90)), int(rng.uniform(6, 11)))
        cv2.ellipse(leaf, c, axes, float(rng.uniform(0, 180)), 0, 360, 1, -1)
    sun = cv2.GaussianBlur(rng.normal(size=shape).astype(np.float32), (0, 0), 6) > 0
    brf = np.where(leaf[..., None].astype(bool), LEAF, SOIL)
    brf *= np.where(sun, 1.0, 0.4)[..., None].astype(np.float32)
    brf *= np.exp(rng.normal(0, 0.07, (*shape, 1))).astype(np.float32)
    wl = np.arange(350.0, 1001.0, 1.0)
    spectrum = Spectrum(wl, 1.2 * np.exp(-(((wl - 560.0) / 300.0) ** 2)) + 0.1)
    bands = []
    for nm in BANDS_NM:
        c1 = 50000.0
        coefs = (c1,) if model == "linear" else (c1, -16.0 * c1)
        bands.append(
            BandSpec(
                f"ms{int(nm)}", nm, 20.0 if nm == 900 else 10.0, ResponseCurve(model, coefs), 1023.0
            )
        )
    e = ils_band_irradiance(spectrum, bands).e_band_w_m2
    dn, exposure = {}, {}
    for i, b in enumerate(bands):
        t = 750.0 * np.pi / (c1 * float(brf[..., i].max()) * e[b.name])
        hl = brf[..., i].astype(np.float64) * e[b.name] * t / np.pi
        d = b.curve.dn(hl) + rng.normal(0.0, 1.0, shape)
        dn[b.name] = np.clip(np.round(d), 0, 1023).astype(np.uint16)
        exposure[b.name] = t
    rgb = np.clip(brf[..., [2, 1, 0]] * 1500.0, 0, 4095).astype(np.uint16)
    return dn, exposure, bands, spectrum, rgb


def timed(fn, repeats: int) -> float:
    fn()  # warm-up (imports, caches)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


#: (key, BBCH, cloudiness, fungicide, ILS factor, seed) of the accuracy dates
ACCURACY_DATES = (
    ("s32", 32.0, 0.0, "32-39-65", 0.975, 10),
    ("s39", 39.0, 0.1, "32-39-65", 1.03, 11),
    ("o39", 39.0, 0.8, "32-39-65", 0.99, 12),
    ("s55n", 55.0, 0.2, "", 1.04, 13),
    ("s65", 65.0, 0.0, "32-39-65", 0.96, 14),
    ("s65n", 65.0, 0.0, "", 1.01, 15),
    ("o65", 65.0, 0.9, "32-39-65", 1.02, 16),
    ("s75n", 75.0, 0.0, "", 0.97, 17),
    ("o75n", 75.0, 0.9, "", 1.05, 18),
    ("s85n", 85.0, 0.1, "", 0.985, 19),
)


def accuracy(resolution: float) -> list[dict]:
    """Simulated dates -> accuracy rows (module docstring)."""
    from datetime import date, datetime
    from datetime import time as dtime

    import pandas as pd

    from phenofuse.config import PanelConfig, RigConfig
    from phenofuse.meteo import vpd_kpa
    from phenofuse.radiometry import (
        observe_panel,
        panel_correction,
        panel_measured_brf,
        sky_conditions,
    )
    from phenofuse.segment.organs import OrganParams
    from phenofuse.simulate import simulate_capture
    from phenofuse.simulate.acquire import render_rig, scene_extent
    from phenofuse.simulate.crop import crop_state, date_of_stage, tt_from_bbch
    from phenofuse.simulate.light import light_at
    from phenofuse.simulate.params import SimulationParams
    from phenofuse.simulate.render import ThermalInputs
    from phenofuse.simulate.rig import thesis_rig, thesis_rig_dict
    from phenofuse.simulate.scene import DAMAGED, EAR, LEAF, SOIL, build_scene
    from phenofuse.simulate.spectra import WAVELENGTHS
    from phenofuse.simulate.targets import panel_toml_dict

    ms = ("ms490", "ms550", "ms680", "ms720", "ms800", "ms900")
    d = thesis_rig_dict(resolution)
    master = d["cameras"]["ms800"]
    cams = {n: {**d["cameras"][n], "position_mm": [0.0] * 3, "rotation_deg": [0.0] * 3} for n in ms}
    geometry = ("width", "height", "fx", "fy", "cx", "cy", "hfov_deg", "vfov_deg")
    cams["rgb"] = {**d["cameras"]["rgb_left"], **{k: master[k] for k in geometry}}
    cams["rgb"].update(position_mm=[0.0] * 3, rotation_deg=[0.0] * 3)
    colocated = RigConfig.model_validate({"master": "ms800", "cameras": cams, "ils": d["ils"]})
    rig = thesis_rig(resolution)
    bands = [BandSpec.from_camera(n, rig.cameras[n]) for n in ms]
    panel = PanelConfig.model_validate(panel_toml_dict())
    p = SimulationParams()
    p.sensor.resolution_scale = resolution
    site = p.campaign
    extent = scene_extent(thesis_rig(1.0), p.scene.camera_height_m, p.scene.margin_m)
    organ_params = OrganParams(sunlit_median_size=1 if resolution < 0.5 else 3)
    rows = []
    for key, stage, cloud, fungicide, factor, seed in ACCURACY_DATES:
        t0 = time.perf_counter()
        day = date_of_stage(date.fromisoformat(site.sowing_date), stage, seed)

        def at(h, m, day=day):
            return pd.Timestamp(datetime.combine(day, dtime(h, m)), tz=site.timezone)

        measured, panel_err = {}, 0.0
        for which, t in (("start", at(11, 0)), ("end", at(14, 0))):
            cap = simulate_capture(
                cloudiness=cloud,
                resolution_scale=resolution,
                seed=seed,
                when=t,
                sensors=list(ms),
                correspondence=False,
                kind="panel",
            )
            obs = observe_panel(cap.images, cap.exposures, bands, panel, which, t.to_pydatetime())
            glob = cap.light.global_horizontal
            true_read = panel_measured_brf(
                obs, bands, ils_band_irradiance(Spectrum(WAVELENGTHS, glob), bands)
            )
            panel_err = max(
                [panel_err] + [abs(true_read[n] / obs.reflectance[n] - 1) for n in true_read]
            )
            ils = Spectrum(WAVELENGTHS, glob * factor)
            measured[which] = (panel_measured_brf(obs, bands, ils_band_irradiance(ils, bands)), obs)
        corr = panel_correction(
            measured["start"][0], measured["end"][0], measured["start"][1].reflectance
        )
        when = at(12, 30)
        light = light_at(when, site.latitude, site.longitude, site.elevation_m, cloud)
        crop = crop_state(tt_from_bbch(stage), (60.0, 60.0, 60.0), fungicide, water_stress=0.1)
        scene = build_scene(crop, extent, p.scene, seed, soil_moisture=0.2, wind_speed_m_s=1.0)
        thermal = ThermalInputs(20.0, vpd_kpa(20.0, 60.0), 0.1, 0.0, 0.2)
        cap = render_rig(
            colocated,
            scene,
            light,
            p.sensor,
            p.light,
            thermal,
            p.scene.heading_deg,
            np.random.default_rng([seed, 991]),
            correspondence=False,
        )
        ils = Spectrum(WAVELENGTHS, light.global_horizontal * factor)
        res = reflectance(
            {n: cap.images[n] for n in ms},
            cap.exposures,
            bands,
            when.to_pydatetime(),
            ils,
            correction=corr,
        )
        labels = cap.renders["ms800"].labels
        worst = {"leaves": 0.0, "soil": 0.0}
        bias = 0.0
        for organ, m in (
            ("leaves", (labels == LEAF) | (labels == DAMAGED)),
            ("soil", labels == SOIL),
        ):
            for i, n in enumerate(res.bands):
                truth, page = cap.renders[n].reflectance[..., 0], res.brf[..., i]
                ok = m & np.isfinite(page)
                if ok.sum() < 100:
                    continue
                err = np.median(page[ok]) / np.median(truth[ok]) - 1
                worst[organ] = max(worst[organ], abs(float(err)))
                bias = max(bias, abs(float(np.median(page[ok] / truth[ok] - 1))))
        sky = sky_conditions(
            when.to_pydatetime(), site.latitude, site.longitude, site.elevation_m, ils
        )
        masks = organ_masks(
            res.brf,
            res.band_nm,
            organ_params,
            sky.cloudiness_index,
            cap.images["rgb"],
            labels == EAR,
        )
        plant = labels != SOIL
        iou = float((masks.plant & plant).sum() / (masks.plant | plant).sum())
        lv = masks.leaves & ((labels == LEAF) | (labels == DAMAGED))
        sunlit = cap.renders["ms800"].sunlit
        sun_acc = float(np.mean(masks.sunlit[lv] == sunlit[lv]))
        dmg = labels == DAMAGED
        f1 = (
            float(2 * (masks.damage & dmg).sum() / (masks.damage.sum() + dmg.sum()))
            if dmg.any()
            else float("nan")
        )
        rows.append(
            {
                "capture": key,
                "bbch": stage,
                "cloudiness": cloud,
                "fungicide": fungicide or "none",
                "ct": round(sky.cloudiness_index, 3),
                "panel_err_pct": round(100 * panel_err, 2),
                "leaf_median_err_pct": round(100 * worst["leaves"], 2),
                "soil_median_err_pct": round(100 * worst["soil"], 2),
                "pixel_bias_pct": round(100 * bias, 2),
                "plant_iou": round(iou, 4),
                "sunny_shady_acc": round(sun_acc, 3),
                "damage_share": round(float(dmg.mean()), 3),
                "damage_f1": round(f1, 3),
                "seconds": round(time.perf_counter() - t0, 1),
            }
        )
        print(rows[-1], flush=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--json", help="also write the results to this JSON file")
    parser.add_argument("--accuracy", action="store_true", help="simulator accuracy table")
    parser.add_argument("--resolution", type=float, default=0.25, help="simulator scale")
    args = parser.parse_args()
    cv2.setNumThreads(2)
    if args.accuracy:
        rows = accuracy(args.resolution)
        import pandas as pd

        print(pd.DataFrame(rows).to_string(index=False))
        if args.json:
            with open(args.json, "w") as f:
                json.dump({"resolution": args.resolution, "rows": rows}, f, indent=2)
        return

    rng = np.random.default_rng(1)
    ref = rng.random((1024, 1280), dtype=np.float32)
    baseline = timed(lambda: np.sort(ref, axis=None), args.repeats)

    when = dt.datetime(2021, 6, 10, 13, 0, tzinfo=dt.UTC)
    results: dict[str, float] = {}
    for model in ("linear", "polynomial"):
        dn, exposure, bands, spectrum, rgb = synthetic_capture(model)
        holder = {}

        def brf_step(dn=dn, exposure=exposure, bands=bands, spectrum=spectrum, holder=holder):
            holder["r"] = reflectance(dn, exposure, bands, when, spectrum)

        results[f"brf_{model}"] = timed(brf_step, args.repeats)
        # Registered bands are float (bilinear resampling): the table-interpolation path.
        dn_float = {k: v.astype(np.float32) for k, v in dn.items()}
        results[f"brf_{model}_float_dn"] = timed(
            lambda d=dn_float, e=exposure, b=bands, s=spectrum: reflectance(d, e, b, when, s),
            args.repeats,
        )
        r = holder["r"]
        results[f"masks_{model}"] = timed(
            lambda r=r, rgb=rgb: organ_masks(r.brf, r.band_nm, cloudiness_index=0.5, rgb=rgb),
            args.repeats,
        )
        results[f"total_{model}"] = results[f"brf_{model}"] + results[f"masks_{model}"]
        results[f"total_{model}_float_dn"] = (
            results[f"brf_{model}_float_dn"] + results[f"masks_{model}"]
        )

    print(
        f"phenofuse radiometry benchmark  ({platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} cores, cv2 threads {cv2.getNumThreads()})"
    )
    print(f"baseline (sort 1280x1024 float32): {baseline:.4f} s")
    print(f"{'step':<28}{'seconds':>10}{'x baseline':>12}{'vs target':>12}")
    for name, sec in results.items():
        vs = f"{sec / TARGET_S:.2f}" if name.startswith("total") else ""
        print(f"{name:<28}{sec:>10.4f}{sec / baseline:>12.2f}{vs:>12}")
    print(f"target: BRF + masks <= {TARGET_S} s per capture on 2 cores")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(
                {"baseline_s": baseline, "seconds": results, "target_s": TARGET_S}, f, indent=2
            )


if __name__ == "__main__":
    main()
