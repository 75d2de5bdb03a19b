"""Benchmark: BRF maps + organ masks for one 1280 x 1024 six-band capture.

Prints seconds per capture for each step (median of repeats) and the ratio against a
baseline run in the same process (sorting one 1280 x 1024 float32 image, a fixed memory-bound
workload), so numbers compare across machines. Target (issue #6): BRF + masks <= 0.3 s on
2 cores.

Run: ``.venv/bin/python benchmarks/radiometry.py [--repeats 7] [--json out.json]``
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--json", help="also write the results to this JSON file")
    args = parser.parse_args()
    cv2.setNumThreads(2)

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
