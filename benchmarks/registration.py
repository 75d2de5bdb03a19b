"""Registration benchmark: per method and camera, plausible %, control-point error (mm),
plant-mask error (%) and seconds per capture, beside the thesis' Table 14 (SPEC §4).

Run: ``.venv/bin/python benchmarks/registration.py [--captures 2] [--scale 1.0] [--threads 2]
[--json benchmarks/results/registration.json]``

Scenes come from :mod:`phenofuse.register.synthetic` (textured ground at 1.6 m, boxes 0.3-0.8 m
high, the master ``ms800`` at 1280 x 1024 and 7 slaves: 490, 550, 680, 720, 900 nm, RGB, thermal).
Until the project simulator replaces them, the numbers measure the methods on a scene whose
relief is harsher than a wheat canopy (every box is a 0.3-0.8 m step).

* plausible %: share of (capture, camera) pairs where the method's own transform passed the
  automatic plausibility checks (else the chain fell back to the DDTM);
* control-point error: mean over 150 true correspondences on the box tops ("canopy") per
  camera, in mm at the point (pixel error x depth / focal); for the plausible runs only;
* plant-mask error: 900 vs 800 nm, % of slave plant pixels not plant in the master;
* seconds per capture: wall time to register all 7 slaves, ``threads`` cores.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import cv2
import numpy as np

from phenofuse.register import RegistrationParams, canopy_distance, register_capture, register_slave
from phenofuse.register.bspline import set_threads
from phenofuse.register.qa import control_point_error_mm, plant_mask_error
from phenofuse.register.synthetic import synthetic_capture
from phenofuse.segment.plant import nir_plant_mask

METHODS = ("ddtm", "sift", "surf", "orb", "akaze", "dft", "ecc", "bspline", "depth")
SLAVES = ["ms490", "ms550", "ms680", "ms720", "ms900", "rgb_left", "thermal"]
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
    "depth": (None, None, None),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--captures", type=int, default=2)
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    cv2.setNumThreads(args.threads)
    set_threads(args.threads)
    p = RegistrationParams()
    p.bspline.threads = args.threads
    full = {n: 1023.0 for n in ["ms800", *SLAVES] if n != "thermal"}
    stats = {m: {s: {"ok": 0, "n": 0, "err": []} for s in SLAVES} for m in METHODS}
    seconds = {m: [] for m in METHODS}
    pme = {m: [] for m in METHODS}
    strategy_s = {"depth": [], "accurate": [], "fast": [], "real-time": []}
    # warm-up: ITK loads its templates lazily (~20 s once per process)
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
    for c in range(args.captures):
        t = time.perf_counter()
        cap = synthetic_capture(scale=args.scale, seed=c, slaves=SLAVES)
        print(f"capture {c}: rendered in {time.perf_counter() - t:.1f} s", flush=True)
        master = cap.images["ms800"]
        mcam = cap.cameras["ms800"]
        depth = cap.depth + np.random.default_rng(c).normal(0, 0.003, cap.depth.shape).astype(
            np.float32
        )
        plant, _ = nir_plant_mask(master, 1023.0)
        d = canopy_distance(depth, plant)  # median depth of the plant pixels (SPEC §4)
        for method in METHODS:
            t0 = time.perf_counter()
            for s in SLAVES:
                kind = "thermal" if s == "thermal" else "rgb" if s.startswith("rgb") else "mono"
                if method == "bspline" and kind == "thermal":
                    continue
                r = register_slave(
                    master,
                    cap.images[s],
                    mcam,
                    cap.cameras[s],
                    [method],
                    p,
                    d,
                    depth if method == "depth" else None,
                    s,
                    kind,
                )
                st = stats[method][s]
                st["n"] += 1
                if r.method == method:
                    st["ok"] += 1
                    P, Q, Z = cap.control_points(s, n=150, seed=c)
                    e = control_point_error_mm(r.transform, P, Q, Z, cap.cameras[s].K[0, 0])
                    st["err"].append(float(np.nanmean(e)))
                    if s == "ms900":
                        sm, _ = nir_plant_mask(r.aligned, 1023.0)
                        pme[method].append(plant_mask_error(plant, sm, np.isfinite(r.aligned)))
            seconds[method].append(time.perf_counter() - t0)
            print(f"  {method:8s} {seconds[method][-1]:6.2f} s", flush=True)
        for strat in strategy_s:
            t0 = time.perf_counter()
            register_capture(
                master,
                cap.slaves,
                cap.cameras,
                RegistrationParams(strategy=strat),
                depth=depth,
                full_scale=full,
            )
            strategy_s[strat].append(time.perf_counter() - t0)
            print(f"  strategy {strat:10s} {strategy_s[strat][-1]:6.2f} s", flush=True)

    rows = []
    print(
        f"\n{'method':8s} {'s/capt':>7s} {'thesis':>7s} | {'err900 mm':>9s} {'thesis':>6s} | "
        f"{'pme900 %':>8s} {'thesis':>6s} | plausible % per camera"
    )
    for m in METHODS:
        e900 = stats[m]["ms900"]["err"]
        th = THESIS[m]
        plaus = {s: (100.0 * v["ok"] / v["n"] if v["n"] else None) for s, v in stats[m].items()}
        errs = {s: (float(np.mean(v["err"])) if v["err"] else None) for s, v in stats[m].items()}
        row = {
            "method": m,
            "seconds_per_capture": float(np.mean(seconds[m])),
            "control_point_error_900_mm": float(np.mean(e900)) if e900 else None,
            "plant_mask_error_900_pct": float(np.mean(pme[m])) if pme[m] else None,
            "plausible_pct": plaus,
            "control_point_error_mm": errs,
            "thesis": {"seconds": th[0], "error_900_mm": th[1], "plant_mask_error_900_pct": th[2]},
        }
        rows.append(row)

        def f(v, w=7, p=2):
            return f"{v:{w}.{p}f}" if v is not None else f"{'NA':>{w}s}"

        pl = " ".join(f"{s[-4:]}:{'NA' if v is None else f'{v:.0f}'}" for s, v in plaus.items())
        print(
            f"{m:8s} {f(row['seconds_per_capture'])} {f(th[0], 7, 1)} | "
            f"{f(row['control_point_error_900_mm'], 9)} {f(th[1], 6, 1)} | "
            f"{f(row['plant_mask_error_900_pct'], 8)} {f(th[2], 6, 1)} | {pl}"
        )
    strat_rows = {k: float(np.mean(v)) for k, v in strategy_s.items()}
    print(
        "\nstrategy seconds per capture (7 slaves, register_capture):",
        {k: round(v, 2) for k, v in strat_rows.items()},
        "| targets: depth <= 3 s, accurate <= 20 s",
    )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(
            json.dumps(
                {
                    "scale": args.scale,
                    "captures": args.captures,
                    "threads": args.threads,
                    "methods": rows,
                    "strategies_seconds": strat_rows,
                },
                indent=2,
            )
        )


if __name__ == "__main__":
    main()
