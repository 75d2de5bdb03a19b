"""The cache never returns stale results: change one input at a time, and exactly the steps
that read it (and the steps that declare them as needs / uses) are computed again.

The expected readers are written down here from what each step does (not from what the code
records), so a step that reads an input without recording it fails this test.
"""

from __future__ import annotations

import json
import tomllib
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tifffile
import tomli_w

from phenofuse.pipeline.runner import run_campaign
from phenofuse.pipeline.steps import STEPS
from phenofuse.simulate import simulate_campaign

pytestmark = [pytest.mark.slow, pytest.mark.timeout(1800)]  # ~40 runs of a small campaign

CANOPY = "C0002"
PANEL = "C0001"  # the first of the two panel captures of the date
PANELS = "panels"  # every panel capture


def _closure(direct: set[str], ran: set[str]) -> set[str]:
    """The steps that read the input, and every step declaring one of them (needs/uses)."""
    out = set(direct)
    for step in STEPS:  # declaration order is execution order
        if set(step.needs + step.uses) & out:
            out.add(step.name)
    return out & ran


def _edit_toml(path: Path, edit: Callable[[dict], None]) -> None:
    data = tomllib.loads(path.read_text())
    edit(data)
    path.write_text(tomli_w.dumps(data))


def _bump_image(path: Path, delta: int = 7) -> None:
    img = tifffile.imread(path)
    if img.dtype.kind == "f":
        img = img + np.float32(0.25)
    else:
        img = np.clip(img.astype(np.int64) + delta, 0, np.iinfo(img.dtype).max).astype(img.dtype)
    tifffile.imwrite(path, img)


def _image(root: Path, capture: str, sensor: str) -> Path:
    rows = pd.read_csv(root / "captures.csv", dtype=str, keep_default_na=False)
    return root / rows.loc[rows.capture_id == capture, sensor].iloc[0]


def _ils(root: Path, capture: str) -> Path:
    return _image(root, capture, "ils")


def _scale_csv_column(path: Path, column_index: int, factor: float) -> None:
    df = pd.read_csv(path)
    col = df.columns[column_index]
    df[col] = df[col] * factor
    df.to_csv(path, index=False)


def _camera(key: str, value) -> Callable[[dict], None]:
    sensor, field = key.split(".")
    return lambda d: d["cameras"][sensor].__setitem__(field, value)


@pytest.fixture(scope="module")
def campaign(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("cache") / "campaign"
    path = simulate_campaign(
        folder,
        "small",
        seed=4,
        resolution_scale=0.1,
        captures_per_plot=1,
        stages_bbch=[65.0],
        treatments=[[60, 60, 60]],
        fungicide=["32-39-65"],
        cloudiness_per_date=[0.0],
        sensor__rgb_resolution_scale=0.25,
    )
    # the ear step must run; at 1/4 resolution (1.3 mm/px) only with a raised limit: the
    # counts do not matter here, and the run takes 4.8 s instead of 13 s at 1/2 resolution
    _edit_toml(path, lambda d: d.setdefault("ears", {}).__setitem__("max_ground_sampling_mm", 2.0))
    _edit_toml(folder / "rig.toml", lambda d: d.__setitem__("ddtm", "rig.ddtm"))
    (folder / "rig.ddtm").write_text(json.dumps({"slaves": {}}))
    return path


def _computed(campaign: Path) -> dict[str, set[str]]:
    summary = run_campaign(campaign, workers=1, progress=False, report=False)
    return {r.capture_id: set(r.computed) for r in summary.results}


def _ran(campaign: Path) -> dict[str, set[str]]:
    """Per capture, the steps that ran (ok or failed: skipped ones are not 'computed')."""
    out = campaign.parent / "results" / "captures"
    return {
        c.name: {
            p.stem
            for p in (c / ".steps").glob("*.json")
            if json.loads(p.read_text())["status"] in ("ok", "failed")
        }
        for c in out.iterdir()
    }


def _nudge_cx(sensor: str) -> Callable[[dict], None]:
    """The principal point moved by half a pixel (a recalibration, not a broken camera)."""

    def edit(d: dict) -> None:
        cam = d["cameras"][sensor]
        cam["cx"] = float(cam.get("cx", cam["width"] / 2)) + 0.5

    return edit


# (name, edit(root), {capture: steps that read the input directly}); "*" = every capture
CHANGES: list[tuple[str, Callable[[Path], None], dict[str, set[str]]]] = [
    (
        "master image",
        lambda r: _bump_image(_image(r, CANOPY, "ms800")),
        {CANOPY: {"register", "plant", "brf"}},
    ),
    ("slave image", lambda r: _bump_image(_image(r, CANOPY, "ms550")), {CANOPY: {"register"}}),
    ("thermal image", lambda r: _bump_image(_image(r, CANOPY, "thermal")), {CANOPY: {"register"}}),
    (
        "left RGB image",  # the left camera is the pair's reference and the RGB camera nearest
        lambda r: _bump_image(_image(r, CANOPY, "rgb_left")),  # the master (register)
        {CANOPY: {"stereo", "ears", "plant", "register"}},
    ),
    *[
        (
            f"{band} image",
            lambda r, b=band: _bump_image(_image(r, CANOPY, b)),
            {CANOPY: {"register"}},
        )
        for band in ("ms490", "ms680", "ms720", "ms900")
    ],
    (
        "right RGB image",
        lambda r: _bump_image(_image(r, CANOPY, "rgb_right")),
        {CANOPY: {"stereo"}},
    ),
    (
        "panel capture image",
        lambda r: _bump_image(_image(r, PANEL, "ms680")),
        {PANEL: {"panel"}, CANOPY: {"brf"}},
    ),
    ("spectrometer file", lambda r: _scale_csv_column(_ils(r, CANOPY), 1, 1.1), {CANOPY: {"brf"}}),
    (
        "slave pose",
        lambda r: _edit_toml(r / "rig.toml", _camera("ms550.position_mm", [1, 2, 3])),
        {CANOPY: {"register"}},
    ),
    (
        "slave response curve",
        lambda r: _edit_toml(r / "rig.toml", _camera("ms550.response_coefficients", [4.0e4])),
        {CANOPY: {"brf"}, PANELS: {"panel"}},
    ),
    (
        "slave band width",
        lambda r: _edit_toml(r / "rig.toml", _camera("ms550.bandwidth_nm", 12.0)),
        {CANOPY: {"brf"}, PANELS: {"panel"}},
    ),
    (
        "slave bit depth",
        lambda r: _edit_toml(r / "rig.toml", _camera("ms550.bit_depth", 12)),
        {CANOPY: {"register", "brf"}, PANELS: {"panel"}},
    ),
    (
        "RGB channel gains",
        lambda r: _edit_toml(r / "rig.toml", _camera("rgb_left.channel_gains", [0.85, 1.0, 0.83])),
        {CANOPY: {"stereo", "plant", "organs"}},
    ),
    (
        "thermal emissivity",  # no step reads it: nothing is recomputed
        lambda r: _edit_toml(r / "rig.toml", _camera("thermal.emissivity", 0.97)),
        {},
    ),
    (
        "RGB intrinsics",
        lambda r: _edit_toml(r / "rig.toml", _nudge_cx("rgb_right")),
        {CANOPY: {"stereo", "register"}},
    ),
    (
        "ILS range",
        lambda r: _edit_toml(
            r / "rig.toml",
            lambda d: d.setdefault("ils", {}).__setitem__("range_nm", [400.0, 900.0]),
        ),
        {CANOPY: {"brf"}},
    ),
    (
        "rig.ddtm",
        lambda r: (r / "rig.ddtm").write_text(json.dumps({"slaves": {}, "note": 1})),
        {CANOPY: {"register"}},
    ),
    (
        "panel.toml",
        lambda r: _edit_toml(
            r / "panel.toml",
            lambda d: d.__setitem__("marker_size_mm", d.get("marker_size_mm", 50) + 1),
        ),
        {PANELS: {"panel"}, CANOPY: {"brf"}},
    ),
    (
        "weather table",
        lambda r: _scale_csv_column(r / "weather.csv", 1, 1.01),  # air temperature
        {CANOPY: {"traits"}},
    ),
]


def _section(name: str, key: str, value) -> Callable[[Path], None]:
    return lambda root: _edit_toml(
        root / "campaign.toml", lambda d: d.setdefault(name, {}).__setitem__(key, value)
    )


def _model_copy(root: Path) -> None:
    """The ear model as a file of the campaign, named by [ears] model_path."""
    from phenofuse.params.ears import BUNDLED_MODEL

    (root / "earnet.onnx").write_bytes(BUNDLED_MODEL.read_bytes())
    _section("ears", "model_path", str(root / "earnet.onnx"))(root)


def _model_touch(root: Path) -> None:
    """Same network, different file content (an ONNX doc string): a new model file."""
    import onnx

    model = onnx.load(root / "earnet.onnx")
    model.doc_string = "retrained"
    onnx.save(model, root / "earnet.onnx")


SECTIONS = [
    (
        "[qc]",
        _section("qc", "saturated_fraction_max", 0.03),
        {CANOPY: {"stereo", "ears", "register", "plant", "brf"}, PANELS: {"panel"}},
    ),
    ("[stereo]", _section("stereo", "uniqueness_ratio", 12), {CANOPY: {"stereo"}}),
    ("[ears]", _section("ears", "iou_threshold", 0.5), {CANOPY: {"ears"}}),
    ("ear model path", _model_copy, {CANOPY: {"ears"}}),
    ("ear model file", _model_touch, {CANOPY: {"ears"}}),
    (
        "[registration]",
        _section("registration", "default_distance_m", 1.55),
        {CANOPY: {"register"}},
    ),
    ("[plant]", _section("plant", "exr_threshold", 0.04), {CANOPY: {"plant"}}),
    ("[radiometry]", _section("radiometry", "panel_tolerance", 0.05), {CANOPY: {"brf"}}),
    ("[organs]", _section("organs", "damage_ndvi", 0.25), {CANOPY: {"organs"}}),
    ("[traits]", _section("traits", "min_organ_pixels", 40), {CANOPY: {"traits"}}),
    ("[site]", _section("site", "latitude", 50.0), {CANOPY: {"brf"}}),
    ("[processing]", _section("processing", "progress", False), {}),
    ("[campaign]", _section("campaign", "description", "another text"), {}),
]


def test_each_input_recomputes_exactly_its_readers(campaign):
    root = campaign.parent
    first = _computed(campaign)
    assert first[CANOPY] and first[PANEL] == {"panel"}
    ran = _ran(campaign)
    assert _computed(campaign) == {c: set() for c in first}  # nothing changed: all cached
    assert "ears" in ran[CANOPY], "the ear step must run for the model-file checks"
    for name, edit, direct in CHANGES + SECTIONS:
        edit(root)
        got = _computed(campaign)
        expected = {}
        for cid in got:
            readers = direct.get(cid, set())
            if cid != CANOPY:
                readers = readers | direct.get(PANELS, set())
            expected[cid] = _closure(readers, ran[cid])
        assert got == expected, name
