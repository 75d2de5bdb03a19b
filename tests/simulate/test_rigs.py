"""The simulator's rigs other than the thesis one: tables, campaigns, truth, sensor model."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
import tifffile
from typer.testing import CliRunner

from phenofuse.config import RigConfig
from phenofuse.simulate import SimulationParams, simulate_campaign, simulate_capture
from phenofuse.simulate.rig import RIGS, rig_config, rig_dict
from phenofuse.simulate.scene import DAMAGED, LEAF
from phenofuse.simulate.spectra import WAVELENGTHS, band_integral
from phenofuse.validate import validate_campaign

#: rig -> (sensors, master key of rig.toml or None, reference frame, stereo pair, ILS)
EXPECTED = {
    "thesis": (
        {"rgb_left", "rgb_right", "ms490", "ms550", "ms680", "ms720", "ms800", "ms900", "thermal"},
        "ms800",
        "ms800",
        ("rgb_left", "rgb_right"),
        True,
    ),
    "micasense": (
        {"ms475", "ms560", "ms668", "ms717", "ms840"},
        "ms840",
        "ms840",
        None,
        True,
    ),
    "rgb_pair": ({"rgb_left", "rgb_right"}, None, "rgb_left", ("rgb_left", "rgb_right"), False),
    "rgb": ({"rgb"}, None, "rgb", None, False),
    "no_ils": (
        {"rgb_left", "rgb_right", "ms490", "ms550", "ms680", "ms720", "ms800", "ms900", "thermal"},
        "ms800",
        "ms800",
        ("rgb_left", "rgb_right"),
        False,
    ),
    "thermal_rgb": ({"rgb", "thermal"}, None, "rgb", None, False),
}

#: MicaSense RedEdge band table: centre and FWHM (nm).
MICASENSE_BANDS = {
    "ms475": (475.0, 20.0),
    "ms560": (560.0, 20.0),
    "ms668": (668.0, 10.0),
    "ms717": (717.0, 10.0),
    "ms840": (840.0, 40.0),
}


def test_every_rig_is_listed():
    assert set(RIGS) == set(EXPECTED)


@pytest.mark.parametrize("name", list(EXPECTED))
def test_rig_tables(name):
    """Each rig.toml table: its sensors, master, stereo pair, light sensor, valid schema."""
    sensors, master, reference, stereo, ils = EXPECTED[name]
    d = rig_dict(name, 0.25)
    rig = RigConfig.model_validate(d)
    assert set(rig.cameras) == sensors
    assert d.get("master") == master
    assert rig.reference == reference
    assert (None if rig.stereo is None else (rig.stereo.left, rig.stereo.right)) == stereo
    assert ("ils" in d) == ils
    # the reference camera is the origin of the rig frame
    assert rig.cameras[reference].position_mm == [0.0, 0.0, 0.0]
    # no two cameras share a pose (each needs registration)
    poses = {tuple(c.position_mm) for c in rig.cameras.values()}
    assert len(poses) == len(rig.cameras)


def test_micasense_table():
    """Bands, bit depth, master and poses of the MicaSense RedEdge-like array."""
    rig = rig_config("micasense", 1.0)
    assert rig.master == "ms840" and rig.bands() == [
        "ms475",
        "ms560",
        "ms668",
        "ms717",
        "ms840",
    ]
    for name, (band, fwhm) in MICASENSE_BANDS.items():
        cam = rig.cameras[name]
        assert (cam.kind, cam.band_nm, cam.bandwidth_nm) == ("mono", band, fwhm)
        assert (cam.width, cam.height, cam.bit_depth, cam.max_dn) == (1280, 960, 12, 4095.0)
        # lenses a few cm apart: within 5 cm of the master, slaves at least 1 cm from it
        dist = np.linalg.norm(cam.position_mm)
        assert dist <= 50.0 and (name == "ms840" or dist >= 10.0), (name, cam.position_mm)
        assert max(abs(a) for a in cam.rotation_deg) < 0.5
    # its own response: per-band c1, none equal to the thesis multispectral c1
    c1 = {n: rig.cameras[n].response_coefficients[0] for n in MICASENSE_BANDS}
    thesis_c1 = rig_config("thesis").cameras["ms800"].response_coefficients[0]
    assert len(set(c1.values())) == 5 and thesis_c1 not in c1.values()


def test_unknown_rig_is_refused():
    with pytest.raises(ValueError, match="micasense"):
        rig_dict("redEdge")
    with pytest.raises(ValueError, match="unknown rig"):
        SimulationParams(rig={"name": "redEdge"})
    import typer

    from phenofuse.simulate.cli import simulate

    app = typer.Typer()
    app.command()(simulate)
    res = CliRunner().invoke(app, ["--out", "unused", "--rig", "redEdge"])
    assert res.exit_code == 2 and "thermal_rgb" in res.output, res.output


@pytest.mark.slow
def test_micasense_dn_follow_its_own_band_and_response():
    """Noise-free DN of every MicaSense-like band = c1 · rho_eff · E_band · t / pi with
    E_band the true spectrum integrated over that camera's own band (840 ± 20 nm, not the
    thesis 800 ± 5 nm), c1 from its rig.toml table; the auto-exposure puts the 99.5th
    percentile at 75 % of the 12-bit full scale (4095), not of a 10-bit one."""
    cap = simulate_capture(
        stage_bbch=65.0, resolution_scale=0.1, seed=2, rig="micasense", correspondence=False
    )
    assert set(cap.images) == set(MICASENSE_BANDS)
    e = cap.light.global_horizontal
    leaf_medians = {}
    for name, (band, fwhm) in MICASENSE_BANDS.items():
        cam = cap.rig.cameras[name]
        e_band = band_integral(WAVELENGTHS, e, band - fwhm / 2, band + fwhm / 2)
        rho = cap.renders[name].reflectance[..., 0].astype(float)
        expected = cam.response_coefficients[0] * rho * e_band * cap.exposures[name] / np.pi
        # float32 shading vs float64 here: 1e-5
        np.testing.assert_allclose(cap.ideal_dn[name], expected, rtol=1e-5)
        assert np.percentile(cap.ideal_dn[name], 99.5) == pytest.approx(0.75 * 4095, rel=0.01)
        assert cap.images[name].max() <= 4095 and cap.images[name].dtype == np.uint16
        lab = cap.renders[name].labels
        leaf_medians[band] = float(np.median(rho[(lab == LEAF) | (lab == DAMAGED)]))
    # green leaves: red absorption < red edge < NIR plateau, each band at its own wavelength
    assert leaf_medians[668.0] < leaf_medians[717.0] < leaf_medians[840.0]
    assert leaf_medians[840.0] > 5 * leaf_medians[668.0]


@pytest.fixture(scope="module", params=list(EXPECTED))
def campaign(request, tmp_path_factory):
    """A tiny campaign of each rig: one plot, one date (BBCH 65), one canopy capture between
    two panel captures, 10 % resolution."""
    out = tmp_path_factory.mktemp(f"rig_{request.param}")
    path = simulate_campaign(
        out,
        "small",
        seed=1,
        rig=request.param,
        resolution_scale=0.1,
        captures_per_plot=1,
        stages_bbch=[65.0],
        treatments=[[60, 60, 60]],
        fungicide=["32-39-65"],
    )
    return request.param, path


@pytest.mark.slow
def test_rig_campaign_validates(campaign):
    name, path = campaign
    report = validate_campaign(path)
    errors = [p for p in report.problems if p.severity == "error"]
    assert not errors, errors
    rig = RigConfig.load(path.parent / "rig.toml")
    assert set(rig.cameras) == EXPECTED[name][0]


@pytest.mark.slow
def test_rig_campaign_files_follow_the_rig(campaign):
    """captures.csv has one image and exposure column per sensor of the rig; ILS files
    exist only for rigs with the spectrometer; images match rig.toml."""
    name, path = campaign
    sensors, _, _, _, ils = EXPECTED[name]
    folder = path.parent
    rig = RigConfig.load(folder / "rig.toml")
    caps = pd.read_csv(folder / "captures.csv", dtype=str, keep_default_na=False)
    image_cols = [c for c in caps.columns if c in rig.cameras]
    assert set(image_cols) == sensors
    assert {c for c in caps.columns if c.startswith("exposure_")} == {
        f"exposure_{s}" for s in sensors
    }
    assert list(caps.kind) == ["panel", "canopy", "panel"]
    if ils:
        assert all((folder / p).is_file() for p in caps.ils)
    else:
        assert (caps.ils == "").all() and not (folder / "ils").exists()
    for s in sensors:
        img = tifffile.imread(folder / caps[s].iloc[1])
        cam = rig.cameras[s]
        assert img.shape[:2] == (cam.height, cam.width)
        if cam.kind == "thermal":
            assert img.dtype == np.float32
        else:
            assert img.dtype == np.uint16 and img.max() <= cam.max_dn
            assert caps[f"exposure_{s}"].astype(float).gt(0).all()


@pytest.mark.slow
def test_rig_truth_follows_the_rig(campaign):
    """Truth rasters for the rig's sensors only, scalars in its reference frame, BRF at its
    own band centres, indices at its NIR / red / red-edge bands."""
    name, path = campaign
    sensors, _, reference, _, ils = EXPECTED[name]
    folder = path.parent
    rig = RigConfig.load(folder / "rig.toml")
    caps = pd.read_csv(folder / "captures.csv", dtype=str, keep_default_na=False)
    cid = caps.capture_id.iloc[1]
    truth = folder / "truth" / cid
    assert {p.name for p in truth.iterdir() if p.is_dir()} - {"correspondence"} == sensors
    summary = json.loads((truth / "summary.json").read_text())
    assert summary["master"] == reference
    labels = tifffile.imread(truth / reference / "labels.tif")
    cam = rig.cameras[reference]
    assert labels.shape == (cam.height, cam.width)
    assert (truth / reference / "height.tif").is_file()
    # the summary's plant share is that of the reference camera's labels
    assert summary["ratio_plant"] == pytest.approx(np.mean((labels >= 1) & (labels <= 4)))
    bands = {f"{rig.cameras[n].band_nm:g}" for n in rig.bands()}
    assert set(summary["brf"]) == bands
    for n in rig.bands():
        refl = tifffile.imread(truth / n / "reflectance.tif")
        got = summary["brf"][f"{rig.cameras[n].band_nm:g}"]["image"]
        assert got == pytest.approx(float(np.median(refl)), rel=1e-6)
    corr = {p.stem for p in (truth / "correspondence").glob("*.tif")}
    assert corr == {s for s in sensors - {reference}} | {
        f"{s}_visible" for s in sensors - {reference}
    }
    if name == "micasense":
        assert summary["index_bands_nm"] == {"nir": 840.0, "red": 668.0, "red_edge": 717.0}
        nir, red = summary["brf"]["840"]["image"], summary["brf"]["668"]["image"]
        assert summary["indices"]["image"]["ndvi"] == pytest.approx((nir - red) / (nir + red))
    if name in ("thesis", "no_ils"):
        assert summary["index_bands_nm"] == {"nir": 800.0, "red": 680.0, "red_edge": 720.0}
    if not bands:
        assert summary["indices"] == {}
    rows = pd.read_csv(folder / "truth" / "captures.csv")
    assert rows.ils_miscalibration.notna().all() == ils
    meta = json.loads((folder / "truth" / "campaign.json").read_text())
    assert meta["rig"] == name and meta["params"]["rig"]["name"] == name
