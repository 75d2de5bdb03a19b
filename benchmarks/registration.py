"""Registration benchmark on SIMULATED captures at 1.6 m: the thesis Table 14 analogue.

Per method and camera: plausible %, mean control-point error (mm), plant-mask error (%, 900
vs 800 nm) and seconds per capture, thesis figures beside (thesis Table 14,
docs/methods/registration.md).

Run: ``.venv/bin/python benchmarks/registration.py [--quick] [--scale 0.5] [--threads 2]
[--json benchmarks/results/registration.json]``

Captures come from :func:`phenofuse.simulate.simulate_capture` (the thesis rig, cameras 1.6 m
above the soil): four conditions, vegetative (BBCH 32) and with ears (BBCH 65), sunny
(cloudiness 0) and overcast (cloudiness 1); ``--quick`` keeps two (BBCH 32 sunny, BBCH 65
overcast) at scale 0.25.

* plausible %: share of captures where the method's own transform passed the automatic
  plausibility checks (else the chain fell back to the DDTM);
* control-point error: mean over 200 true correspondences per camera (the simulator's
  ``correspondence[slave]``, master pixel -> slave pixel, on master plant pixels visible in
  the slave), pixel error in the slave x ground sampling distance at the point (truth depth /
  slave focal length), plausible runs only;
* plant-mask error: % of 900-nm plant pixels (aligned) not plant in the 800-nm master;
* seconds per capture: wall time of the method on all 7 slaves (490, 550, 680, 720, 900 nm,
  left RGB, thermal; B-spline: the 6 optical ones), ``threads`` cores, at the table's scale;
* strategy seconds: ``register_capture`` (QA, fall-backs, fusion included) on one
  full-resolution capture (BBCH 65, sunny; ``--strategy-scale``), the scale the speed targets
  (depth <= 3 s, accurate <= 20 s on 2 cores) refer to. ITK is warmed up first (it loads its
  templates lazily, 10-20 s once per process).

The ``depth`` method is run twice: ``depth_truth`` with the simulator's truth master depth,
``depth`` with the stereo depth of the RGB pair (:func:`phenofuse.stereo.stereo_capture`)
mapped into the master frame as the pipeline does (:func:`reproject_depth`). Strategies
(``register_capture``) are timed with the stereo depth.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import cv2
import numpy as np

from phenofuse.geometry import rig_cameras
from phenofuse.params.stereo import StereoParams
from phenofuse.register import (
    RegistrationParams,
    canopy_distance,
    register_capture,
    register_slave,
    reproject_depth,
)
from phenofuse.register.bspline import set_threads
from phenofuse.register.qa import (
    control_point_error_mm,
    correspondence_control_points,
    plant_mask_error,
)
from phenofuse.register.synthetic import synthetic_capture
from phenofuse.segment.plant import nir_plant_mask
from phenofuse.simulate import simulate_capture
from phenofuse.stereo import stereo_capture

METHODS = ("ddtm", "sift", "surf", "orb", "akaze", "dft", "ecc", "bspline", "depth_truth", "depth")
SLAVES = ["ms490", "ms550", "ms680", "ms720", "ms900", "rgb_left", "thermal"]
CONDITIONS = [(32, 0.0), (32, 1.0), (65, 0.0), (65, 1.0)]
QUICK_CONDITIONS = [(32, 0.0), (65, 1.0)]
STRATEGIES = ("depth", "accurate", "fast", "real-time")
#: Thesis Table 14: s per capture (i7-8700, all cameras), control-point error 900 nm (mm,
#: vegetative set), plant-mask error 900 nm (%, vegetative set).
THESIS = {
    "sift": (4.0, 3.7, 9.7),
    "surf": (6.2, 3.6, 9.5),
    "orb": (1.0, 5.5, 10.6),
    "akaze": (2.7, 3.4, 10.1),
    "ddtm": (2.6, 5.2, 11.7),
    "dft": (41.3, 3.9, 9.7),
    "ecc": (21.9, 3.2, 9.8),
    "bspline": (176.7, 1.9, 7.0),
    "depth_truth": (None, None, None),
    "depth": (None, None, None),
}


def stereo_master_depth(cap, cams, params: RegistrationParams) -> tuple[np.ndarray, float]:
    """Master-frame depth from the RGB stereo pair (as the register step does) and the
    stereo step's plausible-height share (%)."""
    left, right = cams["rgb_left"], cams["rgb_right"]
    res = stereo_capture(
        cap.images["rgb_left"],
        cap.images["rgb_right"],
        left,
        right,
        StereoParams(ground_fallback_distance_m=cap.scene.camera_height),  # as campaign.toml
        channel_gains=cap.rig.cameras["rgb_left"].channel_gains,
    )
    plausible = float(res.traits.get("plausible_height_pct", (0.0, "%"))[0])
    return reproject_depth(res.depth, left, cams["ms800"], params.depth), plausible


def control_points(cap, slave: str, plant: np.ndarray, n: int, seed: int):
    """N true correspondences on master plant pixels visible in ``slave``."""
    return correspondence_control_points(
        cap.correspondence[slave],
        cap.corr_visible[slave],
        cap.renders["ms800"].depth,
        plant,
        n,
        seed,
    )


def kind_of(s: str) -> str:
    return "thermal" if s == "thermal" else "rgb" if s.startswith("rgb") else "mono"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2 conditions at scale 0.25")
    ap.add_argument("--scale", type=float, default=None, help="resolution scale (default 0.5)")
    ap.add_argument(
        "--strategy-scale",
        type=float,
        default=None,
        help="resolution of the capture the strategies are timed on (default 1, quick 0.25)",
    )
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    scale = args.scale or (0.25 if args.quick else 0.5)
    conditions = QUICK_CONDITIONS if args.quick else CONDITIONS
    strategy_scale = args.strategy_scale or (0.25 if args.quick else 1.0)
    cv2.setNumThreads(args.threads)
    set_threads(args.threads)
    p = RegistrationParams()
    p.bspline.threads = args.threads
    stats = {m: {s: {"ok": 0, "n": 0, "err": []} for s in SLAVES} for m in METHODS}
    seconds: dict[str, list[float]] = {m: [] for m in METHODS}
    pme: dict[str, list[float]] = {m: [] for m in METHODS}
    strategy_s: dict[str, list[float]] = {s: [] for s in STRATEGIES}
    per_capture = []
    t_all = time.perf_counter()
    # warm-up: ITK loads its templates lazily (~10-20 s once per process), not timed
    warm = synthetic_capture(scale=0.25, seed=99, slaves=["ms900"])
    register_slave(
        warm.images["ms800"],
        warm.images["ms900"],
        warm.cameras["ms800"],
        warm.cameras["ms900"],
        ["bspline"],
        p,
        1.2,
        name="ms900",
    )
    for i, (bbch, cloud) in enumerate(conditions):
        t = time.perf_counter()
        cap = simulate_capture(
            stage_bbch=bbch, cloudiness=cloud, resolution_scale=scale, seed=10 + i
        )
        cams = rig_cameras(cap.rig)
        t_sim = time.perf_counter() - t
        master = cap.images["ms800"]
        full = {n: c.max_dn for n, c in cap.rig.cameras.items() if c.max_dn is not None}
        plant, _ = nir_plant_mask(master, full["ms800"])
        truth = cap.renders["ms800"].depth
        t = time.perf_counter()
        stereo, plausible = stereo_master_depth(cap, cams, p)
        t_stereo = time.perf_counter() - t
        d = canopy_distance(stereo, plant)
        print(
            f"BBCH {bbch} cloudiness {cloud:g}: simulated {t_sim:.1f} s, stereo {t_stereo:.1f} s "
            f"(plausible heights {plausible:.0f} %, canopy {d:.3f} m)",
            flush=True,
        )
        row = {"bbch": bbch, "cloudiness": cloud, "canopy_distance_m": d, "methods": {}}
        for method in METHODS:
            chain = ["depth"] if method.startswith("depth") else [method]
            depth = truth if method == "depth_truth" else stereo if method == "depth" else None
            t0 = time.perf_counter()
            errs = {}
            for s in SLAVES:
                if method == "bspline" and s == "thermal":
                    continue
                r = register_slave(
                    master,
                    cap.images[s],
                    cams["ms800"],
                    cams[s],
                    chain,
                    p,
                    d,
                    depth,
                    s,
                    kind_of(s),
                    full_scale=full.get(s),
                )
                st = stats[method][s]
                st["n"] += 1
                if r.method == chain[0] and r.transform is not None:
                    st["ok"] += 1
                    P, Q, Z = control_points(cap, s, plant, 200, i)
                    e = control_point_error_mm(r.transform, P, Q, Z, cams[s].K[0, 0])
                    st["err"].append(float(np.nanmean(e)))
                    errs[s] = st["err"][-1]
                    if s == "ms900":
                        sm, _ = nir_plant_mask(r.aligned, full["ms900"])
                        pme[method].append(plant_mask_error(plant, sm, np.isfinite(r.aligned)))
            seconds[method].append(time.perf_counter() - t0)
            row["methods"][method] = {"seconds": seconds[method][-1], "error_mm": errs}
            e900 = errs.get("ms900")
            print(
                f"  {method:11s} {seconds[method][-1]:6.2f} s  err900 "
                f"{'NA' if e900 is None else f'{e900:.2f}'} mm",
                flush=True,
            )
        per_capture.append(row)

    # strategies (what the speed targets refer to): one capture at the strategy scale
    t = time.perf_counter()
    cap = simulate_capture(stage_bbch=65, cloudiness=0.0, resolution_scale=strategy_scale, seed=20)
    cams = rig_cameras(cap.rig)
    full = {n: c.max_dn for n, c in cap.rig.cameras.items() if c.max_dn is not None}
    stereo, _ = stereo_master_depth(cap, cams, p)
    print(
        f"strategy capture BBCH 65 sunny at scale {strategy_scale:g}: "
        f"{time.perf_counter() - t:.1f} s (simulation + stereo)",
        flush=True,
    )
    for strat in STRATEGIES:
        sp = RegistrationParams(strategy=strat)
        sp.bspline.threads = args.threads
        t0 = time.perf_counter()
        register_capture(
            cap.images["ms800"],
            {s: cap.images[s] for s in SLAVES},
            cams,
            sp,
            depth=stereo,
            full_scale=full,
        )
        strategy_s[strat].append(time.perf_counter() - t0)
        print(f"  strategy {strat:10s} {strategy_s[strat][-1]:6.2f} s", flush=True)

    rows = []
    print(
        f"\n{'method':11s} {'s/capt':>7s} {'thesis':>7s} | {'err900 mm':>9s} {'thesis':>6s} | "
        f"{'pme900 %':>8s} {'thesis':>6s} | plausible % / mean error mm per camera"
    )

    def f(v, w=7, p=2):
        return f"{v:{w}.{p}f}" if v is not None else f"{'NA':>{w}s}"

    for m in METHODS:
        e900 = stats[m]["ms900"]["err"]
        th = THESIS[m]
        plaus = {s: (100.0 * v["ok"] / v["n"] if v["n"] else None) for s, v in stats[m].items()}
        errs = {s: (float(np.mean(v["err"])) if v["err"] else None) for s, v in stats[m].items()}
        row = {
            "method": m,
            "seconds_per_capture": float(np.mean(seconds[m])),
            "control_point_error_900_mm": float(np.mean(e900)) if e900 else None,
            "plant_mask_error_900_pct": float(np.nanmean(pme[m])) if pme[m] else None,
            "plausible_pct": plaus,
            "control_point_error_mm": errs,
            "thesis": {"seconds": th[0], "error_900_mm": th[1], "plant_mask_error_900_pct": th[2]},
        }
        rows.append(row)
        cam = " ".join(
            f"{s[-4:]}:{'NA' if plaus[s] is None else f'{plaus[s]:.0f}'}/"
            f"{'NA' if errs[s] is None else f'{errs[s]:.1f}'}"
            for s in SLAVES
        )
        print(
            f"{m:11s} {f(row['seconds_per_capture'])} {f(th[0], 7, 1)} | "
            f"{f(row['control_point_error_900_mm'], 9)} {f(th[1], 6, 1)} | "
            f"{f(row['plant_mask_error_900_pct'], 8)} {f(th[2], 6, 1)} | {cam}"
        )
    strat_rows = {k: float(np.mean(v)) for k, v in strategy_s.items()}
    print(
        f"\nstrategy seconds per capture at scale {strategy_scale:g} (7 slaves, "
        "register_capture, stereo depth):",
        {k: round(v, 2) for k, v in strat_rows.items()},
        "| targets: depth <= 3 s, accurate <= 20 s",
    )
    total = time.perf_counter() - t_all
    load = os.getloadavg()
    print(f"total {total:.0f} s, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(
            json.dumps(
                {
                    "source": "phenofuse.simulate.simulate_capture (cameras 1.6 m above soil)",
                    "scale": scale,
                    "conditions": [{"bbch": b, "cloudiness": c} for b, c in conditions],
                    "strategy_scale": strategy_scale,
                    "threads": args.threads,
                    "load_average": list(load),
                    "total_seconds": total,
                    "methods": rows,
                    "strategies_seconds": strat_rows,
                    "captures": per_capture,
                },
                indent=2,
            )
        )


if __name__ == "__main__":
    main()
