"""Models of the simulated seasons: leave-one-trial-out RMSE against the thesis.

Simulates the ``seasons`` preset (trials 20-F, 20-FP, 21-F, 21-FP, 8 plots each, 144 canopy
and 36 panel captures; thesis Tables 1, 3, 5), runs the pipeline on it, analyses it and
prints, per reference variable, the PLSR validation (random 70/30 splits and leaving each
trial out) beside the thesis' external validation RMSE (Ch. VIII §2.4: LAI 0.95 m²/m², DM
2.19 t/ha, N content 32.14 kgN/ha, %N 0.57, NNI 0.13).

``--write-fixture`` also stores what the analysis reads (the canopy trait table, the
captures, plots, weather temperatures and references, with the provenance) under
``tests/agronomy/data/seasons/``: tests/agronomy/test_seasons_models.py asserts the bars on
it, since rendering and running the preset (about 15 min on 2 cores) does not fit the test
suite. Rerun with ``--write-fixture`` when the pipeline's traits change.

Run: ``.venv/bin/python benchmarks/seasons.py [--seed 0] [--rgb-scale 0.25] [--write-fixture]``
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
FIXTURE = HERE.parent / "tests" / "agronomy" / "data" / "seasons"

#: Thesis Ch. VIII §2.4, external validation RMSE (train 20-F, 20-FP, 21-FP; test 21-F).
THESIS_RMSE = {"lai": 0.95, "dry_matter": 2.19, "n_content": 32.14, "n_pct": 0.57, "nni": 0.13}


def campaign(seed: int, rgb_scale: float) -> Path:
    """Simulate and run the preset once (kept under ``benchmarks/.cache/``)."""
    from phenofuse.pipeline.runner import run_campaign
    from phenofuse.simulate import simulate_campaign

    root = HERE / ".cache" / f"seasons-{seed}-rgb{rgb_scale:g}"
    toml = root / "campaign.toml"
    if not toml.is_file():
        t0 = time.perf_counter()
        simulate_campaign(root, "seasons", seed=seed, sensor__rgb_resolution_scale=rgb_scale)
        print(f"simulated in {time.perf_counter() - t0:.0f} s", flush=True)
    t0 = time.perf_counter()
    run_campaign(toml, workers=2, progress=True, report=False, analyse=False)
    print(f"run in {time.perf_counter() - t0:.0f} s (cached steps are not recomputed)")
    return toml


def write_fixture(toml: Path, seed: int, rgb_scale: float) -> None:
    """The analysis inputs of the run, small enough for the repository (~0.2 MB)."""
    import duckdb
    import pandas as pd

    from phenofuse import __version__
    from phenofuse.config import CampaignConfig
    from phenofuse.pipeline.steps import STEPS

    cfg = CampaignConfig.load(toml)
    root = toml.parent
    FIXTURE.mkdir(parents=True, exist_ok=True)
    con = duckdb.connect(str(cfg.output_dir / "results.duckdb"), read_only=True)
    try:
        con.execute("SET TimeZone = 'UTC'")
        traits = con.execute(
            "SELECT t.capture_id, t.plot_id, t.time, t.organ, t.trait, t.value, t.unit, t.qc "
            "FROM traits t JOIN captures c USING (capture_id) WHERE c.kind = 'canopy' "
            "ORDER BY capture_id, organ, trait"
        ).df()
        captures = con.execute(
            "SELECT capture_id, plot_id, time FROM captures WHERE kind = 'canopy' "
            "ORDER BY time, capture_id"
        ).df()
    finally:
        con.close()
    traits.to_parquet(FIXTURE / "traits.parquet", index=False)
    captures.to_parquet(FIXTURE / "captures.parquet", index=False)
    weather = pd.read_csv(root / "weather.csv", usecols=["time", "air_temperature_c"])
    weather.to_parquet(FIXTURE / "weather.parquet", index=False)
    for name in ("plots.csv", "references.csv"):
        (FIXTURE / name).write_text((root / name).read_text())
    about = {
        "source": "benchmarks/seasons.py --write-fixture",
        "preset": "seasons",
        "seed": seed,
        "resolution_scale": 0.125,
        "rgb_resolution_scale": rgb_scale,
        "phenofuse_version": __version__,
        "step_versions": {s.name: s.version for s in STEPS},
        "latitude": cfg.site.latitude,
        "timezone": cfg.site.timezone,
    }
    (FIXTURE / "about.json").write_text(json.dumps(about, indent=1) + "\n")
    size = sum(p.stat().st_size for p in FIXTURE.iterdir()) / 1e6
    print(f"fixture: {FIXTURE} ({size:.2f} MB)")


def main() -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rgb-scale", type=float, default=0.25,
                    help="resolution of the RGB pair (stereo heights need >= 0.25)")  # fmt: skip
    ap.add_argument("--write-fixture", action="store_true")
    args = ap.parse_args()
    toml = campaign(args.seed, args.rgb_scale)
    from phenofuse.agronomy.campaign import analyse_campaign

    t0 = time.perf_counter()
    result = analyse_campaign(toml)
    elapsed = time.perf_counter() - t0
    models = result.tables["models"]
    rows = {}
    for target, thesis in THESIS_RMSE.items():
        sel = models[models.target == target].set_index("scheme")
        if sel.empty:
            continue
        rows[target] = {
            "n": int(sel["n_samples"].iloc[0]),
            "features": int(sel["n_features"].iloc[0]),
            "random_rmse": round(float(sel.at["random", "rmse"]), 3),
            "random_r2": round(float(sel.at["random", "r2"]), 3),
            "trial_rmse": round(float(sel.at["trial", "rmse"]), 3),
            "trial_r2": round(float(sel.at["trial", "r2"]), 3),
            "thesis_rmse": thesis,
        }
    out = {"seed": args.seed, "rgb_scale": args.rgb_scale, "analyse_s": round(elapsed, 1),
           "models": rows}  # fmt: skip
    print(json.dumps(out, indent=1))
    (HERE / "results").mkdir(exist_ok=True)
    (HERE / "results" / f"seasons-{args.seed}.json").write_text(json.dumps(out, indent=1) + "\n")
    if args.write_fixture:
        write_fixture(toml, args.seed, args.rgb_scale)
    return out


if __name__ == "__main__":
    main()
