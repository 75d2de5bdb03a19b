"""The structure docs/architecture.md describes, and its two walkthroughs, followed literally."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from phenofuse.examples import tiny_campaign
from phenofuse.io.images import write_tiff
from phenofuse.pipeline.framework import Step, StepContext, StepOutput, TraitValue
from phenofuse.pipeline.runner import run_campaign
from phenofuse.pipeline.steps import STEPS

SRC = Path(__file__).resolve().parents[1] / "src" / "phenofuse"


def test_importing_the_configuration_loads_no_stage_and_no_opencv():
    res = subprocess.run(
        [sys.executable, "-X", "importtime", "-c", "import phenofuse.config"],
        capture_output=True,
        text=True,
        check=True,
    )
    modules = {line.rsplit("|", 1)[-1].strip() for line in res.stderr.splitlines()}
    stages = ("stereo", "ears", "register", "radiometry", "segment", "traits", "pipeline")
    loaded = sorted(m for m in modules if m.split(".")[:2] in [["phenofuse", s] for s in stages])
    assert loaded == [], loaded
    assert "cv2" not in modules and "onnxruntime" not in modules and "itk" not in modules


def test_pipeline_modules_and_functions_stay_small():
    for path in (SRC / "pipeline").rglob("*.py"):
        text = path.read_text()
        assert len(text.splitlines()) <= 600, path
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                length = node.end_lineno - node.lineno + 1
                assert length <= 120, f"{path.name}:{node.name} has {length} lines"


def test_the_pipeline_imports_no_command_line_module():
    for path in (SRC / "pipeline").rglob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module:
                parts = node.module.split(".")
                if parts[0] != "phenofuse":  # e.g. distributed.client
                    continue
                bad = [p for p in parts if p == "cli" or p.startswith("cli_")]
                assert not bad, (path, node.module)


# --------------------------------------------------------------- how to add a step
def nir_mean_step(ctx: StepContext) -> StepOutput:
    """Step 3 of the walkthrough: read through ctx, call a stage function, return traits."""
    master = ctx.rig.master
    image = ctx.image(master)
    full_scale = ctx.camera(master).max_dn
    out = StepOutput()
    out.traits.append(
        TraitValue("image", "nir_mean", float(image.mean() / full_scale), "1", "mean_dn")
    )
    return out


NIR_MEAN = Step(
    name="nir_mean",
    func=nir_mean_step,
    sensors=(("master",),),
    outputs=(),
    version="1",
    description="mean 800-nm digital number over full scale",
)


def test_add_a_step_walkthrough(tmp_path):
    campaign = tiny_campaign(tmp_path / "c", n_captures=3, n_plots=1, seed=2)
    steps = (*STEPS, NIR_MEAN)  # step 4: in the pipeline, after the others
    first = run_campaign(campaign, workers=1, progress=False, steps=steps, report=False)
    traits = pd.read_parquet(first.output_dir / "traits.parquet")
    got = traits[traits.trait == "nir_mean"].set_index("capture_id")["value"]
    assert len(got) == 3 and got.between(0, 1).all()  # step 5: its traits appear
    again = run_campaign(campaign, workers=1, progress=False, steps=steps, report=False)
    assert all("nir_mean" not in r.computed for r in again.results)  # a rerun reuses it
    image = campaign.parent / "images" / "C001_ms800.tif"
    write_tiff(image, np.full((128, 160), 700, np.uint16))
    changed = run_campaign(campaign, workers=1, progress=False, steps=steps, report=False)
    recomputed = {r.capture_id for r in changed.results if "nir_mean" in r.computed}
    assert recomputed == {"C001"}  # changing an input it reads recomputes it


def test_a_step_that_writes_what_it_did_not_declare_fails(tmp_path):
    def sloppy(ctx: StepContext) -> StepOutput:
        return StepOutput(rasters={"mystery": np.zeros((4, 4), np.uint8)})

    step = Step(name="sloppy", func=sloppy, sensors=(("master",),), outputs=("labels",))
    campaign = tiny_campaign(tmp_path / "c", n_captures=1, n_plots=1, seed=2)
    res = run_campaign(campaign, workers=1, progress=False, steps=(step,), report=False)
    (record,) = res.results[0].steps
    assert record.status == "failed" and "mystery" in record.message
    assert "declare them" in record.message


def test_a_step_sees_only_the_products_it_declared(tmp_path):
    def reader(ctx: StepContext) -> StepOutput:
        ctx.product("plant")  # written by the plant step, which this step does not declare
        return StepOutput()

    plant = next(s for s in STEPS if s.name == "plant")
    step = Step(name="reader", func=reader, sensors=(("master",),))
    campaign = tiny_campaign(tmp_path / "c", n_captures=1, n_plots=1, seed=2)
    res = run_campaign(campaign, workers=1, progress=False, steps=(plant, step), report=False)
    record = {s.step: s for s in res.results[0].steps}["reader"]
    assert record.status == "failed" and "KeyError" in record.message


def test_an_index_the_rig_cannot_compute_is_a_qc_flag_not_a_silence(tmp_path):
    campaign = tiny_campaign(tmp_path / "c", n_captures=1, n_plots=1, seed=2)  # 800 nm only
    res = run_campaign(campaign, workers=1, progress=False, report=False)
    qc = {q["reason"]: q for q in res.results[0].qc}
    assert "index_unavailable:ndvi" in qc
    assert "680" in qc["index_unavailable:ndvi"]["message"]
    assert "[traits] indices" in qc["index_unavailable:ndvi"]["fix"]


# ------------------------------------------------------- how to add a vegetation index
@pytest.mark.slow
def test_add_an_index_walkthrough(tmp_path, monkeypatch):
    from phenofuse.simulate import simulate_campaign
    from phenofuse.traits.indices import INDICES, Index

    def simple_ratio(r800, r680):
        with np.errstate(invalid="ignore", divide="ignore"):
            return r800 / r680

    # step 1: an entry in the registry
    monkeypatch.setitem(INDICES, "sr", Index("sr", (800.0, 680.0), "R800 / R680", simple_ratio))
    campaign = simulate_campaign(
        tmp_path / "c",
        "small",
        seed=3,
        resolution_scale=0.1,
        captures_per_plot=1,
        stages_bbch=[32.0],
        treatments=[[60, 60, 60]],
        fungicide=["32-39-65"],
    )
    # step 2: named in [traits] indices
    campaign.write_text(campaign.read_text() + '\n[traits]\nindices = ["ndvi", "sr"]\n')
    run_campaign(campaign, workers=1, progress=False, report=False)
    traits = pd.read_parquet(campaign.parent / "results" / "traits.parquet")
    sr = traits[(traits.trait == "sr") & (traits.organ == "leaves")]
    ndvi = traits[(traits.trait == "ndvi") & (traits.organ == "leaves")]
    assert len(sr) == len(ndvi) >= 1
    # step 3: computed per organ; on leaves SR = (1 + NDVI) / (1 - NDVI) up to the medians
    expected = (1 + ndvi["value"].to_numpy()) / (1 - ndvi["value"].to_numpy())
    assert np.allclose(sr["value"].to_numpy(), expected, rtol=0.05)
    # a name not in the registry is refused by validation
    campaign.write_text(campaign.read_text().replace('"sr"', '"pri"'))
    from phenofuse.validate import validate_campaign

    problems = validate_campaign(campaign, check_images=False).errors
    assert any(p.where == "traits.indices" and "pri" in p.message for p in problems)
