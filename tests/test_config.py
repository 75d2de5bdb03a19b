"""The configuration models accept the data contract's minimal files unchanged."""

from __future__ import annotations

import json
import textwrap

import pytest
from pydantic import ValidationError
from typer.testing import CliRunner

from phenofuse.cli import app
from phenofuse.config import CameraConfig, CampaignConfig, RigConfig, iter_fields

MINIMAL_CAMPAIGN = """\
# campaign.toml
[campaign]
name = "trial-21F"
[site]
latitude = 50.551
longitude = 4.746
elevation_m = 160
timezone = "Europe/Brussels"
[paths]
rig = "rig.toml"
captures = "captures.csv"
plots = "plots.csv"
output = "results"          # weather, references, panel: optional keys here
"""

MINIMAL_RIG = """\
# rig.toml  (one table per sensor present; poses relative to the master camera)
master = "ms800"
[cameras.ms800]
kind = "mono"
width = 1280
height = 1024
bit_depth = 10
fx = 1818.0
fy = 1818.0
cx = 640.0
cy = 512.0
distortion = [0.0, 0.0, 0.0, 0.0, 0.0]   # OpenCV k1 k2 p1 p2 k3
position_mm = [0.0, 0.0, 0.0]
rotation_deg = [0.0, 0.0, 0.0]           # x, y, z, applied in that order
band_nm = 800
bandwidth_nm = 10
response_model = "linear"                # DN = sum(c_k * Hlens^k, k = 1..n)
response_coefficients = [52000.0]
[stereo]
left = "rgb_left"
right = "rgb_right"
"""


def test_minimal_campaign_loads(tmp_path):
    p = tmp_path / "campaign.toml"
    p.write_text(MINIMAL_CAMPAIGN)
    cfg = CampaignConfig.load(p)
    assert cfg.site.timezone == "Europe/Brussels"
    assert cfg.output_dir == tmp_path / "results"
    # thesis Ch. VI §4.5 default (docs/methods/organs.md#plant-mask)
    assert cfg.plant.nir_search_range == [20.0, 60.0]


def test_minimal_rig_needs_its_stereo_cameras(tmp_path):
    # The contract's rig names a stereo pair; with the two RGB tables it loads unchanged.
    p = tmp_path / "rig.toml"
    rgb = "\n".join(
        f'[cameras.{n}]\nkind = "rgb"\nwidth = 2560\nheight = 2048\nbit_depth = 12\n'
        f"hfov_deg = 44.3\nvfov_deg = 33.6\nposition_mm = [{x}, 0.0, 0.0]\n"
        for n, x in (("rgb_left", -25.0), ("rgb_right", 25.0))
    )
    p.write_text(MINIMAL_RIG + rgb)
    rig = RigConfig.load(p)
    assert rig.reference == "ms800"
    assert rig.cameras["ms800"].response_coefficients == [52000.0]
    # focal length derived from the field of view: 2560 / 2 / tan(22.15°) = 3144.4 px
    assert rig.cameras["rgb_left"].focal_x == pytest.approx(3144.4, abs=0.1)
    # and the minimal rig without its RGB tables is rejected with the reason
    p.write_text(MINIMAL_RIG)
    with pytest.raises(ValidationError, match="stereo.left = 'rgb_left' is not a camera"):
        RigConfig.load(p)


def test_camera_rules():
    with pytest.raises(ValidationError, match="band_nm"):
        CameraConfig(kind="mono", width=10, height=10, bit_depth=10, fx=10)
    with pytest.raises(ValidationError, match="fx"):
        CameraConfig(kind="thermal", width=10, height=10)
    cam = CameraConfig(kind="thermal", width=640, height=480, hfov_deg=33, vfov_deg=25)
    assert cam.max_dn is None
    assert cam.fov_deg == pytest.approx((33, 25))


def test_every_field_has_a_description():
    for model in (CampaignConfig, RigConfig):
        for key, _default, _unit, desc in iter_fields(model):
            assert desc, f"{model.__name__}.{key} has no description"


def test_cli_schema_and_defaults():
    runner = CliRunner()
    res = runner.invoke(app, ["config", "schema", "--file", "rig"])
    assert res.exit_code == 0
    schema = json.loads(res.stdout)
    assert "cameras" in schema["properties"]
    res = runner.invoke(app, ["config", "defaults"])
    assert res.exit_code == 0
    assert "plant.exr_threshold" in res.stdout and "0.05" in res.stdout
    assert "qc.saturated_fraction_max" in res.stdout


def test_unknown_keys_are_kept(tmp_path):
    p = tmp_path / "campaign.toml"
    p.write_text(
        MINIMAL_CAMPAIGN
        + textwrap.dedent("""
        [plant]
        exr_treshold = 0.1
    """)
    )
    cfg = CampaignConfig.load(p)
    assert cfg.plant.model_extra == {"exr_treshold": 0.1}
