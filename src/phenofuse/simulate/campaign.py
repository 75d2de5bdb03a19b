"""Write a synthetic campaign folder (data contract of docs/data-format.md) plus ``truth/``."""

from __future__ import annotations

import csv
import json
from concurrent.futures import ThreadPoolExecutor
from datetime import date, datetime, time, timedelta
from pathlib import Path

import numpy as np
import pandas as pd
import tifffile
import tomli_w

from phenofuse.config import CampaignConfig, PanelConfig, RigConfig
from phenofuse.io.tables import PLOT_COLUMNS, PLOT_OPTIONAL, WEATHER_COLUMNS, manifest_columns
from phenofuse.meteo import sun_positions
from phenofuse.simulate import rig as sim_rig
from phenofuse.simulate import targets as tg
from phenofuse.simulate.acquire import CaptureResult, render_rig, scene_extent
from phenofuse.simulate.crop import (
    crop_state,
    daily_mean_temperature,
    date_of_stage,
    reference_rows,
    thermal_time,
    tt_from_bbch,
    yield_reference,
)
from phenofuse.simulate.light import light_at
from phenofuse.simulate.params import CampaignParams, SimulationParams, TrialParams
from phenofuse.simulate.render import ThermalInputs
from phenofuse.simulate.scene import build_scene
from phenofuse.simulate.spectra import WAVELENGTHS
from phenofuse.simulate.truth import write_capture_truth

#: Fertilisation x protection scenarios of trial 20-FP (thesis Table 5).
TABLE5 = [
    (n, f)
    for f in ("", "39", "32-55", "32-39-65")
    for n in ((40, 40, 40), (60, 60, 60), (80, 60, 60), (100, 80, 80))
]

#: Fertilisation levels of trials 20-F and 21-F (thesis Table 3; N at tillering, stem
#: elongation, flag leaf, kgN/ha).
TABLE3 = [
    (0, 0, 0),
    (30, 30, 30),
    (40, 40, 40),
    (50, 40, 55),
    (60, 60, 60),
    (80, 40, 60),
    (90, 30, 60),
    (105, 105, 105),
]

#: The four N levels of Table 5 without fungicide and with the full protection (BBCH 32, 39
#: and 65): the FP trials of the ``seasons`` preset (8 of the 16 scenarios).
TABLE5_EXTREMES = [(n, f) for n, f in TABLE5 if f in ("", "32-39-65")]

#: The ``seasons`` preset: (trial, variety, sowing date, sowing density grains/m², stages)
#: of thesis Table 1. The F trials were kept under full fungicide protection; lodging in
#: July 2021 prevented imaging of 21-F and 21-FP from BBCH 85 on (thesis Ch. III §3.2).
SEASON_TRIALS = [
    ("20-F", "Mentor", "2019-11-07", 250.0, [30.0, 39.0, 65.0, 75.0, 85.0]),
    ("20-FP", "Vertikal", "2019-11-05", 250.0, [30.0, 39.0, 65.0, 75.0, 85.0]),
    ("21-F", "Mentor", "2020-10-20", 275.0, [30.0, 39.0, 65.0, 75.0]),
    ("21-FP", "Vertikal", "2020-10-27", 300.0, [30.0, 39.0, 65.0, 75.0]),
]

#: Columns of the simulated ``plots.csv``: the required ones, the simulated treatment factors
#: (N doses at tillering, stem elongation, flag leaf; fungicide stages), the optional ones.
SIM_PLOT_COLUMNS = (*PLOT_COLUMNS, "n_tillering", "n_stem", "n_flag", "fungicide", *PLOT_OPTIONAL)


def preset_params(preset: str, seed: int = 0) -> SimulationParams:
    """Parameters of a preset: ``small``, ``trial``, ``seasons`` or ``calibration``."""
    p = SimulationParams(seed=seed)
    if preset == "small":
        p.sensor.resolution_scale = 0.25
        p.campaign.name = "sim-small"
    elif preset == "trial":
        p.sensor.resolution_scale = 0.5
        p.campaign.name = "sim-trial-20FP"
        p.campaign.trial = "20-FP"
        p.campaign.variety = "Vertikal"
        p.campaign.sowing_date = "2019-11-05"
        p.campaign.treatments = [list(map(float, n)) for n, _ in TABLE5]
        p.campaign.fungicide = [f for _, f in TABLE5]
        p.campaign.stages_bbch = [30.0, 39.0, 65.0, 75.0, 85.0]
        p.campaign.cloudiness_per_date = [0.0, 0.5, 0.1, 0.8, 0.2]
        p.campaign.captures_per_plot = 2
    elif preset == "seasons":
        # four trials over two seasons, one capture per plot and date at 1/8 resolution:
        # 32 plots x 5 (2020) or 4 (2021) dates = 144 canopy captures
        p.sensor.resolution_scale = 0.125
        p.campaign.name = "sim-seasons"
        p.campaign.captures_per_plot = 1
        p.campaign.harvest_references = True
        p.campaign.cloudiness_per_date = [0.0, 0.4, 0.1, 0.7, 0.2, 0.0, 0.5, 0.3, 0.1]
        trials = []
        for trial, variety, sowing, density, stages in SEASON_TRIALS:
            scen = (
                [(list(map(float, n)), f) for n, f in TABLE5_EXTREMES]
                if trial.endswith("FP")
                else [(list(map(float, n)), "32-39-65") for n in TABLE3]
            )
            trials.append(
                TrialParams(
                    trial=trial,
                    variety=variety,
                    sowing_date=sowing,
                    plant_density=density,
                    treatments=[n for n, _ in scen],
                    fungicide=[f for _, f in scen],
                    stages_bbch=stages,
                )
            )
        p.campaign.trials = trials
    elif preset == "calibration":
        p.sensor.resolution_scale = 0.25
        p.campaign.name = "sim-calibration"
    else:
        raise ValueError(f"unknown preset {preset!r}: choose small, trial, seasons or calibration")
    return p


def _apply_overrides(p: SimulationParams, overrides: dict) -> SimulationParams:
    """Apply ``section__field=value`` or plain ``field=value`` overrides (searched in every
    section); ``rig="NAME"`` chooses the rig (``rig__name``)."""
    data = p.model_dump()
    for key, value in overrides.items():
        if key == "rig" and isinstance(value, str):  # rig="micasense" = rig__name
            data["rig"]["name"] = value
            continue
        if "__" in key:
            sec, fld = key.split("__", 1)
            data[sec][fld] = value
            continue
        if key in data:
            data[key] = value
            continue
        for sec in ("campaign", "sensor", "scene", "light", "calibration"):
            if key in data[sec]:
                data[sec][key] = value
                break
        else:
            raise KeyError(f"unknown simulation parameter {key!r}")
    return SimulationParams.model_validate(data)


def _write_toml(path: Path, data: dict) -> None:
    path.write_bytes(tomli_w.dumps(data).encode())


def _weather(
    p: SimulationParams, sowing: date, last: date, capture_days: list[date]
) -> pd.DataFrame:
    """Hourly weather over the season plus 5-minute records on capture days."""
    import pvlib

    c = p.campaign
    tz = c.timezone
    hourly = pd.date_range(
        pd.Timestamp(sowing, tz=tz),
        pd.Timestamp(last + timedelta(days=1), tz=tz),
        freq="1h",
        inclusive="left",
    )
    fine = [
        pd.date_range(
            pd.Timestamp(d, tz=tz) + pd.Timedelta(hours=9),
            pd.Timestamp(d, tz=tz) + pd.Timedelta(hours=16),
            freq="5min",
        )
        for d in capture_days
    ]
    times = hourly
    for f in fine:
        times = times.union(f)
    rng = np.random.default_rng([p.seed, 17])
    loc = pvlib.location.Location(c.latitude, c.longitude, tz, c.elevation_m)
    cs = loc.get_clearsky(times, model="simplified_solis")
    days = np.array([t.date() for t in times])
    tmean = np.array([daily_mean_temperature(d, p.seed) for d in days])
    hour = np.array([t.hour + t.minute / 60 for t in times])
    t_air = tmean + 4.0 * np.sin(2 * np.pi * (hour - 9) / 24)
    rh = np.clip(
        75 - 20 * np.sin(2 * np.pi * (hour - 9) / 24) + rng.normal(0, 5, len(times)), 30, 100
    )
    wind = np.clip(2.5 + rng.normal(0, 1.0, len(times)), 0.2, None)
    cloud_day = {d: float(np.clip(rng.beta(1.2, 1.5), 0, 1)) for d in sorted(set(days))}
    for i, d in enumerate(capture_days):
        cloud_day[d] = p.campaign.cloudiness_per_date[i % len(p.campaign.cloudiness_per_date)]
    cloud = np.array([cloud_day[d] for d in days])
    k_dir = (1 - cloud) ** 1.5
    ghi = cs["ghi"].values * (1 - 0.75 * cloud**3.4)
    zen, _ = sun_positions(times, c.latitude, c.longitude, c.elevation_m)
    mu = np.clip(np.cos(np.radians(zen)), 0, None)
    direct = cs["dni"].values * k_dir * mu
    diffuse = np.clip(ghi - direct, 0, None)
    rain = np.where(rng.uniform(size=len(times)) < 0.05, rng.exponential(1.0, len(times)), 0.0)
    return pd.DataFrame(
        {
            "time": [t.isoformat() for t in times],
            "air_temperature_c": np.round(t_air, 2),
            "relative_humidity_pct": np.round(rh, 1),
            "wind_speed_m_s": np.round(wind, 2),
            "sw_direct_w_m2": np.round(direct, 1),
            "sw_diffuse_w_m2": np.round(diffuse, 1),
            "precipitation_mm": np.round(rain, 2),
            "_date": days,
        }
    )


def _write_image(path: Path, image: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tifffile.imwrite(path, image, photometric="rgb" if image.ndim == 3 else "minisblack")


def _write_ils(path: Path, spectrum: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["wavelength_nm", "irradiance_w_m2_nm"])
        for wl, e in zip(WAVELENGTHS, spectrum, strict=True):
            w.writerow([f"{wl:.1f}", f"{e:.6f}"])


def simulate_campaign(
    out_dir: str | Path, preset: str = "small", seed: int = 0, rig: str = "thesis", **overrides
) -> Path:
    """Simulate a campaign folder and its ground truth.

    Parameters
    ----------
    out_dir
        Folder to write (created).
    preset
        ``"small"`` (2 plots x 2 dates x 2 captures, quarter resolution), ``"trial"``
        (trial 20-FP, 16 scenarios x 5 dates x 2 captures, half resolution), ``"seasons"``
        (trials 20-F, 20-FP, 21-F, 21-FP, 8 plots each, 5 or 4 dates, 1 capture, 1/8
        resolution; ``treatments_per_trial`` / ``stages_per_trial`` make it smaller) or
        ``"calibration"`` (chessboards, heated-disk target, panel exposure series).
    seed
        Seed of every random draw.
    rig
        Rig taking the images (:data:`phenofuse.simulate.rig.RIGS`): ``thesis``,
        ``micasense``, ``rgb_pair``, ``rgb``, ``no_ils``, ``thermal_rgb``.
    **overrides
        Any :class:`~phenofuse.simulate.params.SimulationParams` field, by name
        (``resolution_scale=0.5``) or as ``section__field`` (``campaign__blocks=2``).

    Returns
    -------
    pathlib.Path
        Path of the written ``campaign.toml``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    p = _apply_overrides(preset_params(preset, seed), {"rig": rig, **overrides})
    if preset == "calibration":
        if p.rig.name != "thesis":
            raise ValueError(
                f"the calibration preset renders the thesis rig only, not {p.rig.name!r}"
            )
        from phenofuse.simulate.calibration import write_calibration_set

        return write_calibration_set(out, p)
    return _write_campaign(out, p)


def _rig(p: SimulationParams) -> dict:
    """``rig.toml`` content of the campaign's rig at its resolution."""
    return sim_rig.rig_dict(
        p.rig.name,
        p.sensor.resolution_scale,
        rgb_scale=p.sensor.rgb_resolution_scale,
        distortion_k1=p.sensor.distortion_k1 if p.sensor.distortion else 0.0,
        response_model=p.sensor.response_model,
        polynomial_c2_ratio=p.sensor.polynomial_c2_ratio,
        vignetting=p.sensor.vignetting,
    )


def _study_section(name: str) -> dict:
    """``[study]`` of a simulated campaign: MIAPPE's description, saying it is simulated."""
    n_factor = {"unit": "kg N/ha", "description": "mineral N applied (simulated crop model)"}
    return {
        "investigation_title": f"{name}: simulated wheat field trial (phenofuse digital twin)",
        "investigation_description": "Synthetic close-range multi-sensor captures of wheat "
        "micro-plots rendered by the phenofuse simulator, with their ground truth",
        "license": "CC0-1.0",
        "institution": "phenofuse simulator (no real institution)",
        "country": "BE",
        "site_name": "simulated micro-plots (site coordinates of Gembloux, Belgium)",
        "design_description": "Simulated plots: one plot per treatment and block; nitrogen "
        "rates split over tillering, stem elongation and flag leaf, fungicide programme",
        "design_type": "randomized complete block design",
        "observation_unit_description": "micro-plot imaged from 1.6 m by the field platform",
        "growth_facility_description": "simulated field: flat soil, no irrigation",
        "cultural_practices": "simulated: sowing date per plot in plots.csv",
        "people": [{"name": "phenofuse simulator", "role": "data submitter"}],
        "factors": {
            "n_tillering": {"name": "nitrogen fertilisation at tillering", **n_factor},
            "n_stem": {"name": "nitrogen fertilisation at stem elongation", **n_factor},
            "n_flag": {"name": "nitrogen fertilisation at flag leaf", **n_factor},
            "fungicide": {
                "name": "fungicide programme",
                "description": "BBCH stages of the fungicide applications",
            },
        },
    }


def write_common(out: Path, p: SimulationParams, rig_dict: dict, extra_paths: dict) -> Path:
    """Write rig.toml, panel.toml and campaign.toml; return the campaign.toml path."""
    c = p.campaign
    _write_toml(out / "rig.toml", rig_dict)
    _write_toml(out / "panel.toml", tg.panel_toml_dict())
    camp = {
        "campaign": {"name": c.name, "description": f"phenofuse simulator, seed {p.seed}"},
        "site": {
            "latitude": c.latitude,
            "longitude": c.longitude,
            "elevation_m": c.elevation_m,
            "timezone": c.timezone,
        },
        "paths": {
            "rig": "rig.toml",
            "captures": "captures.csv",
            "plots": "plots.csv",
            "output": "results",
            "panel": "panel.toml",
            **extra_paths,
        },
        # the rig's mounting height above the mean soil: the ground distance of the stereo
        # step once the canopy hides the soil (a real platform's nominal height)
        "stereo": {"ground_fallback_distance_m": float(p.scene.camera_height_m)},
        "study": _study_section(c.name),
    }
    _write_toml(out / "campaign.toml", camp)
    CampaignConfig.load(out / "campaign.toml")
    RigConfig.load(out / "rig.toml")
    PanelConfig.load(out / "panel.toml")
    return out / "campaign.toml"


def campaign_trials(c: CampaignParams) -> list[TrialParams]:
    """The trials of a campaign: ``c.trials``, or the one trial of the single-trial fields.

    A trial without ``stages_bbch`` takes the campaign's; ``c.treatments_per_trial`` and
    ``c.stages_per_trial`` keep that many treatments / stages of every trial, evenly spaced
    through its list.
    """
    if c.trials:
        trials = [t.model_copy(deep=True) for t in c.trials]
    else:
        trials = [
            TrialParams(
                trial=c.trial,
                variety=c.variety,
                sowing_date=c.sowing_date,
                treatments=c.treatments,
                fungicide=c.fungicide,
                blocks=c.blocks,
            )
        ]
    for t in trials:
        if len(t.treatments) != len(t.fungicide):
            raise ValueError(f"trial {t.trial}: one fungicide entry per treatment is needed")
        if c.treatments_per_trial is not None:
            keep = _evenly(len(t.treatments), c.treatments_per_trial)
            t.treatments = [t.treatments[i] for i in keep]
            t.fungicide = [t.fungicide[i] for i in keep]
        if t.stages_bbch is None:
            t.stages_bbch = list(c.stages_bbch)
        if c.stages_per_trial is not None:
            t.stages_bbch = [
                t.stages_bbch[i] for i in _evenly(len(t.stages_bbch), c.stages_per_trial)
            ]
    return trials


def _evenly(n: int, k: int) -> list[int]:
    """``k`` indices of ``range(n)`` evenly spaced, first and last included (all if k >= n)."""
    if k >= n:
        return list(range(n))
    return sorted({int(round(x)) for x in np.linspace(0, n - 1, k)})


def _write_campaign(out: Path, p: SimulationParams) -> Path:
    c = p.campaign
    rig_dict = _rig(p)
    rig = RigConfig.model_validate(rig_dict)
    sensors = list(rig.cameras)
    trials = campaign_trials(c)
    sowings = [date.fromisoformat(t.sowing_date) for t in trials]
    # imaging dates of each trial (its own sowing and stages); the campaign images every
    # trial due on a date in one session, dates in calendar order
    trial_days = [
        [date_of_stage(sow, b, p.seed) for b in t.stages_bbch]
        for t, sow in zip(trials, sowings, strict=True)
    ]
    days = sorted({d for ds in trial_days for d in ds})
    weather = _weather(p, min(sowings), max(days), days)
    weather[list(WEATHER_COLUMNS)].to_csv(out / "weather.csv", index=False)

    plots = []
    k = 0
    for ti, t in enumerate(trials):
        for blk in range(1, t.blocks + 1):
            for tr, (n, f) in enumerate(zip(t.treatments, t.fungicide, strict=True)):
                k += 1
                plots.append(
                    {
                        "plot_id": f"P{k:03d}",
                        "trial": t.trial,
                        "block": blk,
                        "treatment": f"T{tr + 1:02d}",
                        "n_tillering": n[0],
                        "n_stem": n[1],
                        "n_flag": n[2],
                        "fungicide": f,
                        "sowing_date": t.sowing_date,
                        "variety": t.variety,
                        "_trial": ti,
                    }
                )
    pd.DataFrame(plots)[list(SIM_PLOT_COLUMNS)].to_csv(out / "plots.csv", index=False)

    def state(pl: dict, tt: float):
        t = trials[pl["_trial"]]
        n = (pl["n_tillering"], pl["n_stem"], pl["n_flag"])
        return crop_state(tt, n, pl["fungicide"], plant_density=t.plant_density)

    extent = scene_extent(full_rig(p.rig.name), p.scene.camera_height_m, p.scene.margin_m)
    has_ils = sim_rig.rig_has_ils(p.rig.name)
    capture_rows, truth_rows, ref_rows, crop_rows = [], [], [], []
    rng_date = np.random.default_rng([p.seed, 3])
    miscal = {
        d.isoformat(): float(1 + rng_date.normal(0, p.light.ils_miscalibration_sd)) for d in days
    }
    final_tt = tt_from_bbch(89)
    cap_no = 0
    writer = ThreadPoolExecutor(1)  # file writing overlaps the next render
    pending = None
    for di, day in enumerate(days):
        cloud_date = c.cloudiness_per_date[di % len(c.cloudiness_per_date)]
        t_start = pd.Timestamp(datetime.combine(day, time(0, 0)), tz=c.timezone) + pd.Timedelta(
            hours=c.start_hour
        )
        wday = weather[weather["_date"] == day]
        today = [ti for ti, ds in enumerate(trial_days) if day in ds]
        tt_of = {ti: thermal_time(sowings[ti], day, p.seed) for ti in today}
        plots_today = [pl for pl in plots if pl["_trial"] in tt_of]
        rain_3d = weather[(weather["_date"] <= day) & (weather["_date"] > day - timedelta(days=3))][
            "precipitation_mm"
        ].sum()
        moisture = float(np.clip(0.15 + rain_3d / 15.0, 0, 1))
        seq = []
        if c.panel_captures:
            seq.append(("panel", None, 0))
        for pl in plots_today:
            for pos in range(c.captures_per_plot):
                seq.append(("canopy", pl, pos))
        if c.panel_captures:
            seq.append(("panel", None, 1))
        rng_cap = np.random.default_rng([p.seed, di, 11])
        for si, (kind, pl, pos) in enumerate(seq):
            when = t_start + pd.Timedelta(seconds=si * c.capture_interval_s)
            cap_no += 1
            cid = f"C{cap_no:04d}"
            cloud = float(
                np.clip(cloud_date + (rng_cap.normal(0, 0.05) if cloud_date > 0 else 0.0), 0, 1)
            )
            light = light_at(
                when,
                c.latitude,
                c.longitude,
                c.elevation_m,
                cloud,
                p.light.aerosol_turbidity_500nm,
                p.light.precipitable_water_cm,
                p.light.ozone_atm_cm,
            )
            wrow = _nearest_weather(wday, when)
            thermal = ThermalInputs.from_weather(
                float(wrow["air_temperature_c"]),
                float(wrow["relative_humidity_pct"]),
                cloud,
                water_stress=0.1,
                soil_moisture=moisture,
            )
            if kind == "canopy":
                pi_ = plots.index(pl)
                crop = state(pl, tt_of[pl["_trial"]])
                scene = build_scene(
                    crop,
                    extent,
                    p.scene,
                    seed=_seed(p.seed, pi_, pos, di),
                    layout_seed=_seed(p.seed, pi_, pos),
                    soil_moisture=moisture,
                    wind_speed_m_s=float(wrow["wind_speed_m_s"]),
                )
            else:
                tex, names, rhos = tg.panel_texture(5)
                scene = tg.scene_with_target(
                    tex,
                    names,
                    rhos,
                    extent,
                    p.scene,
                    distance_m=1.0,
                    centre_xy=(
                        float(rng_cap.uniform(-0.05, 0.05)),
                        float(rng_cap.uniform(-0.04, 0.04)),
                    ),
                    rotation_deg=(
                        float(rng_cap.normal(0, 2)),
                        float(rng_cap.normal(0, 2)),
                        float(rng_cap.uniform(-15, 15)),
                    ),
                    soil_moisture=moisture,
                    seed=p.seed + cap_no,
                )
            rng = np.random.default_rng([p.seed, cap_no, 5])
            cap = render_rig(
                rig,
                scene,
                light,
                p.sensor,
                p.light,
                thermal,
                p.scene.heading_deg,
                rng,
                correspondence=c.write_correspondence and kind == "canopy",
            )
            row = {
                "capture_id": cid,
                "plot_id": pl["plot_id"] if pl else "",
                "time": when.isoformat(),
                "kind": kind,
            }
            for s in sensors:
                row[s] = f"images/{day.isoformat()}/{cid}_{s}.tif"
            for s in sensors:
                row[f"exposure_{s}"] = "" if cap.exposures[s] is None else f"{cap.exposures[s]:.6f}"
            row["ils"] = f"ils/{day.isoformat()}/{cid}.csv" if has_ils else ""
            capture_rows.append(row)
            base = {
                "capture_id": cid,
                "plot_id": row["plot_id"],
                "kind": kind,
                "time": row["time"],
                "date": day.isoformat(),
                "ils_miscalibration": miscal[day.isoformat()] if has_ils else None,
                "soil_moisture": moisture,
            }
            # files are written on a background thread while the next capture renders;
            # one capture at most waits in memory
            if pending is not None:
                truth_rows.append(pending.result())
            pending = writer.submit(
                _store_capture,
                out,
                cap,
                row,
                sensors,
                light.global_horizontal * miscal[day.isoformat()],
                c.write_correspondence and kind == "canopy",
                base,
            )
        for pi_, pl in enumerate(plots):
            if pl["_trial"] not in tt_of:
                continue
            crop = state(pl, tt_of[pl["_trial"]])
            final = state(pl, final_tt).yield_t_ha
            rrng = np.random.default_rng([p.seed, pi_, di, 23])
            for var, val, unit in reference_rows(crop, rrng, final, c.harvest_references):
                ref_rows.append(
                    {
                        "plot_id": pl["plot_id"],
                        "date": day.isoformat(),
                        "variable": var,
                        "value": round(val, 4),
                        "unit": unit,
                    }
                )
            crop_rows.append(
                {
                    "plot_id": pl["plot_id"],
                    "date": day.isoformat(),
                    **crop.as_dict(),
                    "final_yield_t_ha": final,
                }
            )

    harvest = [date_of_stage(sow, 89, p.seed) for sow in sowings]
    if c.harvest_references:  # the grain yield of every plot, once, on its harvest day
        for pi_, pl in enumerate(plots):
            final = state(pl, final_tt).yield_t_ha
            var, val, unit = yield_reference(final, np.random.default_rng([p.seed, pi_, 29]))
            ref_rows.append(
                {
                    "plot_id": pl["plot_id"],
                    "date": harvest[pl["_trial"]].isoformat(),
                    "variable": var,
                    "value": round(val, 4),
                    "unit": unit,
                }
            )
    if pending is not None:
        truth_rows.append(pending.result())
    writer.shutdown(wait=True)
    cap_df = pd.DataFrame(capture_rows)
    cap_df[manifest_columns(sensors)].to_csv(out / "captures.csv", index=False)
    pd.DataFrame(ref_rows).to_csv(out / "references.csv", index=False)
    (out / "truth").mkdir(exist_ok=True)
    pd.DataFrame(truth_rows).to_csv(out / "truth" / "captures.csv", index=False)
    pd.DataFrame(crop_rows).to_csv(out / "truth" / "crop.csv", index=False)
    (out / "truth" / "campaign.json").write_text(
        json.dumps(
            {
                "seed": p.seed,
                "params": p.model_dump(),
                "rig": p.rig.name,
                "dates": [d.isoformat() for d in days],
                "trials": [
                    {
                        "trial": t.trial,
                        "sowing_date": t.sowing_date,
                        "stages_bbch": t.stages_bbch,
                        "dates": [d.isoformat() for d in ds],
                        "harvest_date": h.isoformat(),
                    }
                    for t, ds, h in zip(trials, trial_days, harvest, strict=True)
                ],
                "ils_miscalibration": miscal if has_ils else {},
                "scene_extent_m": list(extent),
            },
            indent=1,
            default=str,
        )
    )
    return write_common(
        out, p, rig_dict, {"weather": "weather.csv", "references": "references.csv"}
    )


def _store_capture(
    out: Path,
    cap: CaptureResult,
    row: dict,
    sensors: list[str],
    ils_spectrum: np.ndarray,
    correspondence: bool,
    base: dict,
) -> dict:
    """Write a capture's images, ILS file (rigs with the spectrometer) and truth folder;
    return its truth-table row."""
    for s in sensors:
        _write_image(out / row[s], cap.images[s])
    if row["ils"]:
        _write_ils(out / row["ils"], ils_spectrum)
    sc_ = write_capture_truth(cap, out / "truth" / row["capture_id"], correspondence=correspondence)
    flat = dict(base)
    for key, val in sc_.items():
        if isinstance(val, (int, float)) or val is None:
            flat[key] = val
    for band, organs in sc_.get("brf", {}).items():
        for o, v in organs.items():
            flat[f"brf_{band}_{o}"] = v
    for o, ind in (sc_.get("indices") or {}).items():
        for kname, v in (ind or {}).items():
            flat[f"{kname}_{o}"] = v
    for kname, v in sc_.get("cwsi_inputs", {}).items():
        flat[kname] = v
    for name, ears in sc_.get("ears_by_camera", {}).items():  # an ear detector's own frame
        if cap.rig.cameras[name].kind == "rgb":
            flat[f"ear_count_visible_{name}"] = ears["count_visible"]
            flat[f"ear_density_frame_m2_{name}"] = ears["density_frame_m2"]
    return flat


def full_rig(name: str = "thesis") -> RigConfig:
    """A rig at full resolution (the scene footprint does not depend on the resolution)."""
    return RigConfig.model_validate(sim_rig.rig_dict(name, 1.0))


def _nearest_weather(wday: pd.DataFrame, when: pd.Timestamp) -> pd.Series:
    t = pd.to_datetime(wday["time"], utc=True)
    i = int(np.argmin(np.abs((t - when.tz_convert("UTC")).dt.total_seconds().values)))
    return wday.iloc[i]


def _seed(*keys: int) -> int:
    return int(np.random.SeedSequence(list(keys)).generate_state(1)[0])


__all__ = ["simulate_campaign", "preset_params"]
