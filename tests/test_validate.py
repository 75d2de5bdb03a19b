"""`phenofuse validate`: every error class is reported, naming the file and key or row."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import tifffile
from typer.testing import CliRunner

from phenofuse.cli import app
from phenofuse.examples import tiny_campaign
from phenofuse.validate import validate_campaign


@pytest.fixture(scope="module")
def pristine(tmp_path_factory) -> Path:
    return tiny_campaign(tmp_path_factory.mktemp("pristine") / "c", n_captures=4, n_plots=2)


@pytest.fixture
def campaign(pristine, tmp_path) -> Path:
    dst = tmp_path / "c"
    shutil.copytree(pristine.parent, dst)
    return dst / "campaign.toml"


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text, f"{old!r} not in {path.name}"
    path.write_text(text.replace(old, new, 1))


def _errors(campaign: Path):
    return validate_campaign(campaign).errors


def _one(campaign: Path, file: str, where: str, words: str):
    errs = _errors(campaign)
    hits = [e for e in errs if e.file.endswith(file) and where in e.where and words in e.message]
    assert hits, f"no error in {file} at {where!r} mentioning {words!r}; got:\n" + "\n".join(
        map(str, errs)
    )
    return hits[0]


def test_pristine_campaign_is_clean(campaign):
    report = validate_campaign(campaign)
    assert report.ok, [str(p) for p in report.problems]


def test_toml_syntax(campaign):
    _edit(campaign, 'name = "tiny"', 'name = "tiny')
    err = _one(campaign, "campaign.toml", "", "invalid TOML")
    assert "line" in err.message  # tomllib names the line


def test_wrong_value_names_key(campaign):
    _edit(campaign, "latitude = 50.551", "latitude = 150.0")
    _one(campaign, "campaign.toml", "site.latitude", "less than or equal to 90")


def test_missing_required_key(campaign):
    _edit(campaign, "longitude = 4.746\n", "")
    _one(campaign, "campaign.toml", "site.longitude", "required key is missing")


def test_bad_timezone(campaign):
    _edit(campaign, 'timezone = "Europe/Brussels"', 'timezone = "CEST"')
    _one(campaign, "campaign.toml", "site.timezone", "IANA")


def test_missing_path(campaign):
    _edit(campaign, 'plots = "plots.csv"', 'plots = "plot.csv"')
    _one(campaign, "campaign.toml", "paths.plots", "does not exist")


def test_rig_error_names_camera_key(campaign):
    _edit(campaign.parent / "rig.toml", "bit_depth = 10", "bit_depth = 100")
    _one(campaign, "rig.toml", "cameras.ms800.bit_depth", "less than or equal to 32")


def test_bad_sensor_name(campaign):
    _edit(campaign.parent / "rig.toml", "[cameras.rgb_right]", "[cameras.RGB-Right]")
    _edit(campaign.parent / "rig.toml", 'right = "rgb_right"', 'right = "RGB-Right"')
    _one(campaign, "rig.toml", "cameras", "sensor name 'RGB-Right'")


def test_manifest_column_not_in_rig(campaign):
    _edit(campaign.parent / "captures.csv", ",rgb_right,", ",rgb_rigth,")
    err = _one(campaign, "captures.csv", "column 'rgb_rigth'", "not a camera of rig.toml")
    assert "did you mean 'rgb_right'" in err.message


def test_image_size_vs_rig(campaign):
    img = campaign.parent / "images" / "C002_ms800.tif"
    tifffile.imwrite(img, np.zeros((100, 100), np.uint16))
    _one(campaign, "captures.csv", "line 3, column 'ms800'", "rig.toml expects 160 x 128")


def test_naive_time(campaign):
    _edit(campaign.parent / "captures.csv", "2021-05-04T13:22:00+02:00", "2021-05-04T13:22:00")
    _one(campaign, "captures.csv", "line 3, column 'time'", "no UTC offset")


def test_duplicate_capture_id(campaign):
    _edit(campaign.parent / "captures.csv", "C002,", "C001,")
    _one(campaign, "captures.csv", "line 3, column 'capture_id'", "already used on line 2")


def test_missing_image_file(campaign):
    (campaign.parent / "images" / "C003_rgb_left.tif").unlink()
    _one(campaign, "captures.csv", "line 4, column 'rgb_left'", "not found")


def test_exposure_in_milliseconds(campaign):
    _edit(campaign.parent / "captures.csv", ",0.0088,", ",2.0e1,")
    _one(campaign, "captures.csv", "line 2, column 'exposure_ms800'", "seconds")


def test_unknown_plot(campaign):
    _edit(campaign.parent / "captures.csv", "C001,P01,", "C001,P99,")
    _one(campaign, "captures.csv", "line 2, column 'plot_id'", "'P99' is not in plots.csv")


def test_duplicate_plot(campaign):
    _edit(campaign.parent / "plots.csv", "P02,", "P01,")
    _one(campaign, "plots.csv", "line 3", "duplicate plot_id 'P01'")


def test_weather_units(campaign):
    lines = [
        "time,air_temperature_c,relative_humidity_pct,wind_speed_m_s,sw_direct_w_m2,"
        "sw_diffuse_w_m2,precipitation_mm"
    ]
    for h in range(5):
        lines.append(f"2021-05-04T{10 + h:02d}:00:00+02:00,291.5,0.6,2.0,500,100,0")
    (campaign.parent / "weather.csv").write_text("\n".join(lines) + "\n")
    _edit(campaign, 'output = "results"', 'output = "results"\nweather = "weather.csv"')
    err = _one(campaign, "weather.csv", "line 2, column 'air_temperature_c'", "plausible range")
    assert "Kelvin" in err.message
    _one(campaign, "weather.csv", "column 'relative_humidity_pct'", "percent")


def test_all_problems_reported_at_once_and_exit_code(campaign):
    _edit(campaign, "latitude = 50.551", "latitude = 150.0")
    _edit(campaign.parent / "captures.csv", "C002,", "C001,")
    (campaign.parent / "images" / "C003_rgb_left.tif").unlink()
    assert len(_errors(campaign)) >= 3
    res = CliRunner().invoke(app, ["validate", str(campaign)])
    assert res.exit_code == 2
    assert "site.latitude" in res.output and "line 3" in res.output and "line 4" in res.output


def _edit_rig(campaign: Path, camera: str, **values) -> None:
    import tomllib

    import tomli_w

    path = campaign.parent / "rig.toml"
    rig = tomllib.loads(path.read_text())
    for key, value in values.items():
        if value is None:
            rig["cameras"][camera].pop(key, None)
        else:
            rig["cameras"][camera][key] = value
    path.write_text(tomli_w.dumps(rig))


def test_rgb_camera_without_channel_gains_is_a_warning(campaign):
    _edit_rig(campaign, "rgb_left", channel_gains=None)
    report = validate_campaign(campaign)
    assert report.ok  # the run can go on
    hits = [p for p in report.warnings if p.where == "cameras.rgb_left.channel_gains"]
    assert hits and "grey card" in hits[0].message


def test_channel_gains_are_checked(campaign):
    _edit_rig(campaign, "rgb_left", channel_gains=[1.0, 0.0, 1.0])
    _one(campaign, "rig.toml", "cameras.rgb_left", "channel_gains must be > 0")


# --------------------------------------------------------------------------------------
# Every problem of every file in one pass
# --------------------------------------------------------------------------------------


def _find(report, file: str, where: str, words: str, severity: str | None = None):
    hits = [
        p
        for p in report.problems
        if p.file.endswith(file)
        and p.where == where
        and words in p.message
        and (severity is None or p.severity == severity)
    ]
    return hits[0] if hits else None


def _need(report, file: str, where: str, words: str, severity: str | None = None):
    hit = _find(report, file, where, words, severity)
    assert hit is not None, (
        f"no {severity or 'problem'} in {file} at {where!r} with {words!r}:\n"
        + ("\n".join(map(str, report.problems)))
    )
    return hit


def test_rig_error_does_not_hide_the_rest(campaign):
    rig = campaign.parent / "rig.toml"
    _edit(rig, "bit_depth = 10", "bit_depth = 100\nbandwith_nm = 12")  # error + typo in ms800
    _edit(rig, 'right = "rgb_right"', 'right = "rgb_right"\nrigth = "rgb_right"')
    (campaign.parent / "images" / "C003_rgb_left.tif").unlink()
    (campaign.parent / "images" / "C002_ms800.tif").unlink()  # camera whose table has errors
    tifffile.imwrite(
        campaign.parent / "images" / "C004_rgb_right.tif",
        np.zeros((10, 10, 3), np.uint16),
        photometric="rgb",
    )
    report = validate_campaign(campaign)
    _need(report, "rig.toml", "cameras.ms800.bit_depth", "less than or equal to 32", "error")
    typo = _need(report, "rig.toml", "stereo.rigth", "did you mean 'right'?", "warning")
    assert typo.fix == "rename it to 'right'"
    _need(report, "rig.toml", "cameras.ms800.bandwith_nm", "did you mean 'bandwidth_nm'?")
    _need(report, "captures.csv", "line 4, column 'rgb_left'", "not found", "error")
    _need(report, "captures.csv", "line 3, column 'ms800'", "not found", "error")
    # the valid cameras are still checked in full
    _need(report, "captures.csv", "line 5, column 'rgb_right'", "rig.toml expects 160 x 128")
    # the camera with errors is still a camera of the rig, not an unknown column
    assert not [p for p in report.problems if "ms800" in p.where and "not a camera" in p.message]


def test_campaign_error_does_not_hide_its_typos(campaign):
    _edit(campaign, "latitude = 50.551", "latitude = 150.0")
    _edit(campaign, "[stereo]", "[plant]\nexr_treshold = 0.1\n\n[stereo]")
    (campaign.parent / "images" / "C003_rgb_left.tif").unlink()
    report = validate_campaign(campaign)
    _need(report, "campaign.toml", "site.latitude", "less than or equal to 90", "error")
    _need(report, "campaign.toml", "plant.exr_treshold", "did you mean 'exr_threshold'?")
    _need(report, "captures.csv", "line 4, column 'rgb_left'", "not found", "error")


def test_stereo_names_checked_beside_a_camera_error(campaign):
    rig = campaign.parent / "rig.toml"
    _edit(rig, "bit_depth = 10", "bit_depth = 100")
    _edit(rig, 'left = "rgb_left"', 'left = "rgb_lft"')
    report = validate_campaign(campaign)
    _need(report, "rig.toml", "cameras.ms800.bit_depth", "less than or equal to 32", "error")
    _need(report, "rig.toml", "stereo.left", "'rgb_lft' is not a camera of the rig", "error")


def test_unreadable_rig_still_checks_the_manifest(campaign):
    _edit(campaign.parent / "rig.toml", 'master = "ms800"', 'master = "ms800')
    (campaign.parent / "images" / "C003_rgb_left.tif").unlink()
    _edit(campaign.parent / "captures.csv", "C001,P01,", "C001,P99,")
    report = validate_campaign(campaign)
    _need(report, "rig.toml", "", "invalid TOML", "error")
    _need(report, "captures.csv", "line 4, column 'rgb_left'", "not found", "error")
    _need(report, "captures.csv", "line 2, column 'plot_id'", "'P99' is not in plots.csv")
    assert not [p for p in report.problems if "not a camera" in p.message]


# --------------------------------------------------------------------------------------
# [traits] indices
# --------------------------------------------------------------------------------------


def test_unknown_index_is_a_configuration_error(campaign):
    _edit(campaign, "[stereo]", '[traits]\nindices = ["ndvi", "NDRE", "gndvi"]\n\n[stereo]')
    report = validate_campaign(campaign)
    gndvi = _need(report, "campaign.toml", "traits.indices", "'gndvi'", "error")
    assert "ndvi, ndre, cirededge" in gndvi.message and gndvi.fix
    upper = _need(report, "campaign.toml", "traits.indices", "'NDRE'", "error")
    assert "did you mean 'ndre'?" in upper.message
    assert not [p for p in report.errors if "unknown index 'ndvi'" in p.message]
    assert not gndvi.where.startswith("line ")  # stops the run: the step would fail on it


# --------------------------------------------------------------------------------------
# Exposures
# --------------------------------------------------------------------------------------


def test_exposure_in_milliseconds_message(campaign):
    _edit(campaign.parent / "captures.csv", ",0.0088,", ",12,")
    err = _need(report := validate_campaign(campaign), "captures.csv",
                "line 2, column 'exposure_ms800'", "", "error")  # fmt: skip
    assert "exposures are in seconds: 12 looks like milliseconds (0.012 s)" in err.message
    assert "0.012" in err.fix
    assert report.errors == [err]


def test_exposure_over_one_second_is_a_warning(campaign):
    _edit(
        campaign.parent / "captures.csv", ",0.001,0.001,images/ils.csv", ",2.5,0.001,images/ils.csv"
    )
    report = validate_campaign(campaign)
    assert report.ok, [str(p) for p in report.errors]
    w = _need(report, "captures.csv", "line 2, column 'exposure_rgb_left'", "", "warning")
    assert "2.5 looks like milliseconds (0.0025 s)" in w.message and w.fix


@pytest.mark.parametrize("value", ["0", "-0.004"])
def test_non_positive_exposure_is_an_error(campaign, value):
    _edit(campaign.parent / "captures.csv", ",0.0088,", f",{value},")
    _need(validate_campaign(campaign), "captures.csv", "line 2, column 'exposure_ms800'",
          "must be > 0", "error")  # fmt: skip


# --------------------------------------------------------------------------------------
# Image content: bit depth, thermal, band centres
# --------------------------------------------------------------------------------------


def _images(campaign: Path, sensor: str) -> list[Path]:
    return sorted((campaign.parent / "images").glob(f"C*_{sensor}.tif"))


def test_bit_depth_below_the_data_is_an_error(campaign):
    for img in _images(campaign, "ms800"):  # 16-bit data, rig.toml says 10 bits
        data = tifffile.imread(img).astype(np.uint16) * 40
        data[0, 0] = 40000
        tifffile.imwrite(img, data)
    report = validate_campaign(campaign)
    err = _need(report, "rig.toml", "cameras.ms800.bit_depth", "values up to 40000", "error")
    assert "saturated" in err.message and "bit_depth = 16" in err.fix
    assert "fix: set bit_depth = 16" in str(err)
    quick = validate_campaign(campaign, check_images=False)
    assert not [p for p in quick.problems if "bit_depth" in p.where]


def test_one_image_above_full_scale_is_a_row_problem(campaign):
    img = campaign.parent / "images" / "C003_ms800.tif"  # sampled: C001, C003, C004
    data = tifffile.imread(img)
    data[0, 0] = 5000
    tifffile.imwrite(img, data)
    report = validate_campaign(campaign)
    err = _need(report, "captures.csv", "line 4, column 'ms800'", "exceed the full scale 1023")
    assert err.severity == "error"
    assert not [p for p in report.problems if p.where == "cameras.ms800.bit_depth"]


def test_uint8_images_with_12_bit_depth_are_a_warning(campaign):
    for img in _images(campaign, "rgb_left"):
        tifffile.imwrite(img, (tifffile.imread(img) // 16).astype(np.uint8), photometric="rgb")
    report = validate_campaign(campaign)
    assert report.ok, [str(p) for p in report.errors]
    w = _need(report, "rig.toml", "cameras.rgb_left.bit_depth", "uint8", "warning")
    assert "bit_depth = 12" in w.message and "bit_depth = 8" in w.fix


def test_data_in_the_bottom_bits_is_a_warning(campaign):
    _edit_rig(campaign, "ms800", bit_depth=16)  # the images are 10-bit
    report = validate_campaign(campaign)
    assert report.ok
    w = _need(report, "rig.toml", "cameras.ms800.bit_depth", "of the full scale 65535", "warning")
    assert "bit_depth = 10" in w.fix


def _add_thermal(campaign: Path, make, bit_depth: int | None = None) -> None:
    """A thermal camera in rig.toml and a thermal column whose images ``make(i)`` draws."""
    import tomllib

    import tomli_w

    rig_path = campaign.parent / "rig.toml"
    rig = tomllib.loads(rig_path.read_text())
    cam = {"kind": "thermal", "width": 40, "height": 30, "hfov_deg": 33.0}
    if bit_depth is not None:
        cam["bit_depth"] = bit_depth
    rig["cameras"]["thermal"] = cam
    rig_path.write_text(tomli_w.dumps(rig))
    cap = campaign.parent / "captures.csv"
    lines = cap.read_text().splitlines()
    lines[0] += ",thermal"
    for i in range(1, len(lines)):
        name = f"images/T{i}.tif"
        tifffile.imwrite(campaign.parent / name, make(i))
        lines[i] += f",{name}"
    cap.write_text("\n".join(lines) + "\n")


def _celsius(i: int) -> np.ndarray:
    return (22.0 + np.random.default_rng(i).normal(0, 1.5, (30, 40))).astype(np.float32)


def test_float_celsius_thermal_is_clean(campaign):
    _add_thermal(campaign, _celsius)
    report = validate_campaign(campaign)
    assert report.ok and not [p for p in report.problems if "thermal" in p.where], [
        str(p) for p in report.problems
    ]


def test_float_thermal_with_bit_depth_is_an_error(campaign):
    _add_thermal(campaign, _celsius, bit_depth=14)
    err = _need(validate_campaign(campaign), "rig.toml", "cameras.thermal.bit_depth", "°C", "error")
    assert "judge it black" in err.message and "remove bit_depth" in err.fix


def test_integer_thermal_counts_are_an_error(campaign):
    _add_thermal(campaign, lambda i: np.full((30, 40), 7400 + i, np.uint16))
    err = _need(validate_campaign(campaign), "captures.csv", "line 2, column 'thermal'",
                "raw counts", "error")  # fmt: skip
    assert "uint16" in err.message and "float32 °C" in err.fix


def test_kelvin_thermal_is_a_warning(campaign):
    _add_thermal(campaign, lambda i: _celsius(i) + np.float32(273.15))
    report = validate_campaign(campaign)
    assert report.ok
    w = _need(report, "captures.csv", "line 2, column 'thermal'", "Kelvin?", "warning")
    assert "273.15" in w.fix


_XMP = (
    '<x:xmpmeta xmlns:x="adobe:ns:meta/"><rdf:RDF '
    'xmlns:rdf="http://www.w3.org/1999/02/22-rdf-syntax-ns#"><rdf:Description '
    'xmlns:Camera="http://pix4d.com/1.0"><Camera:BandName>NIR</Camera:BandName>'
    "<Camera:CentralWavelength>{nm}</Camera:CentralWavelength>"
    "<Camera:WavelengthFWHM>40</Camera:WavelengthFWHM></rdf:Description></rdf:RDF></x:xmpmeta>"
)


def _with_band_metadata(campaign: Path, nm: float, json_description: bool = False) -> None:
    for img in _images(campaign, "ms800"):
        data = tifffile.imread(img)
        if json_description:
            tifffile.imwrite(img, data, description=f'{{"band_nm": {nm}}}')
        else:
            xmp = _XMP.format(nm=nm).encode()
            tifffile.imwrite(img, data, extratags=[(700, 1, len(xmp), xmp, True)])


def test_band_centre_in_xmp_differs_from_rig(campaign):
    _with_band_metadata(campaign, 842)  # rig.toml: 800 nm, 10 nm wide
    report = validate_campaign(campaign)
    assert report.ok
    w = _need(report, "rig.toml", "cameras.ms800.band_nm", "842 nm", "warning")
    assert "XMP Camera:CentralWavelength" in w.message and "± 5 nm" in w.message
    assert "band_nm = 842 and bandwidth_nm = 40" in w.fix


def test_band_centre_within_half_the_bandwidth_is_fine(campaign):
    _with_band_metadata(campaign, 804)
    report = validate_campaign(campaign)
    assert not [p for p in report.problems if "band_nm" in p.where]


def test_band_centre_in_json_description(campaign):
    _with_band_metadata(campaign, 720, json_description=True)
    _need(validate_campaign(campaign), "rig.toml", "cameras.ms800.band_nm", "720 nm", "warning")


def test_image_reads_are_bounded(campaign, monkeypatch):
    import phenofuse.validate as v

    calls: list[Path] = []
    real = v.image_summary
    monkeypatch.setattr(v, "image_summary", lambda p: calls.append(p) or real(p))
    monkeypatch.setattr(v, "IMAGES_PER_SENSOR", 2)
    validate_campaign(campaign)
    assert len(calls) == 3 * 2  # 3 sensors x 2 of their 4 images: the first and the last
    assert {p.name for p in calls if "ms800" in p.name} == {"C001_ms800.tif", "C004_ms800.tif"}
    calls.clear()
    shapes: list[Path] = []
    monkeypatch.setattr(v, "image_shape", lambda p: shapes.append(p))
    validate_campaign(campaign, check_images=False)
    assert calls == [] and shapes == []


# --------------------------------------------------------------------------------------
# fix texts, row-level plot problems
# --------------------------------------------------------------------------------------


def test_problem_text_with_and_without_fix():
    from phenofuse.validate import Problem

    bare = Problem("error", "rig.toml", "cameras.ms800.bit_depth", "too small")
    assert str(bare) == "error: rig.toml [cameras.ms800.bit_depth]: too small"
    fixed = Problem("error", "rig.toml", "", "too small", "set bit_depth = 16")
    assert str(fixed) == "error: rig.toml: too small; fix: set bit_depth = 16"


def test_cli_prints_the_fix(campaign):
    _edit(campaign.parent / "captures.csv", ",0.0088,", ",12,")
    res = CliRunner().invoke(app, ["validate", str(campaign)])
    assert res.exit_code == 2
    out = " ".join(res.output.split())  # the console wraps long lines
    assert "looks like milliseconds" in out and "fix: write 0.012 in exposure_ms800" in out


def test_unknown_plot_is_a_row_level_error(campaign):
    _edit(campaign.parent / "captures.csv", "C002,P02,", "C002,P99,")
    _edit(campaign.parent / "rig.toml", "bit_depth = 10", "bit_depth = 100")  # rig with errors
    report = validate_campaign(campaign)
    hits = [p for p in report.problems if "'P99'" in p.message]
    assert len(hits) == 1, [str(p) for p in report.problems]
    (p,) = hits
    assert (p.severity, p.where) == ("error", "line 3, column 'plot_id'") and p.fix


def test_a_retired_rig_key_says_what_replaced_it(tmp_path):
    example = Path(__file__).resolve().parents[1] / "examples" / "tiny"
    shutil.copytree(example, tmp_path / "tiny", ignore=shutil.ignore_patterns("results"))
    rig = tmp_path / "tiny" / "rig.toml"
    rig.write_text(rig.read_text().replace("[stereo]\n", '[stereo]\ncalibration = "pair.json"\n'))
    report = validate_campaign(tmp_path / "tiny" / "campaign.toml", check_images=False)
    (p,) = [p for p in report.warnings if p.where == "stereo.calibration"]
    assert "calibrate stereo" in p.message and p.fix.startswith("remove the key")


# --------------------------------------------------------------------------------------
# Real rigs: RGB rule without gains, PNG / JPEG images, ILS coverage
# --------------------------------------------------------------------------------------


def _write_ils(path: Path, lo: float, hi: float) -> None:
    wl = np.arange(lo, hi + 0.5, 1.0)
    rows = "\n".join(f"{w:.1f},{0.9:.4f}" for w in wl)
    path.write_text("wavelength_nm,irradiance_w_m2_nm\n" + rows + "\n")


def _rgb_to_jpeg(campaign: Path, camera: str = "rgb_left") -> None:
    """The camera's images as 8-bit JPEGs (as a consumer camera writes them)."""
    import cv2

    csv = campaign.parent / "captures.csv"
    for img in _images(campaign, camera):
        data = tifffile.imread(img).astype(np.float64)
        eight = np.clip(data / 4095 * 255, 0, 255).astype(np.uint8)
        assert cv2.imwrite(
            str(img.with_suffix(".jpg")), eight[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95]
        )
        img.unlink()
        _edit(csv, f"images/{img.name}", f"images/{img.stem}.jpg")
    _edit_rig(campaign, camera, bit_depth=8)


def test_channel_gains_warning_states_the_rule_the_run_applies(campaign):
    from phenofuse.config import PlantMaskParams

    _edit_rig(campaign, "rgb_left", channel_gains=None)
    (p,) = [p for p in validate_campaign(campaign).warnings if p.where.endswith("channel_gains")]
    rule = PlantMaskParams().rgb_rule(False)
    assert rule in p.message and "Otsu" in rule and "else below the fixed 0.05" in rule
    # a [plant] table changes the rule, and validate's sentence with it
    campaign.write_text(campaign.read_text() + "\n[plant]\nexr_threshold = 0.03\n")
    (p,) = [p for p in validate_campaign(campaign).warnings if p.where.endswith("channel_gains")]
    assert "fixed 0.03" in p.message


def test_jpeg_images_are_accepted_and_flagged_nonlinear(campaign):
    _rgb_to_jpeg(campaign)
    report = validate_campaign(campaign)
    assert report.ok, [str(p) for p in report.errors]
    assert not [p for p in report.problems if "readable" in p.message]
    hit = _need(report, "rig.toml", "cameras.rgb_left", "8-bit JPEG", "warning")
    assert "sRGB" in hit.message and "not physical" in hit.message
    # a JPEG in a column that is not a camera is recognised as images
    csv = campaign.parent / "captures.csv"
    _edit(csv, "rgb_left,", "rgb_leftt,")
    _need(validate_campaign(campaign), "captures.csv", "column 'rgb_leftt'", "holds image paths")


def test_ils_records_short_of_the_cloudiness_range_are_a_warning(campaign):
    _write_ils(campaign.parent / "images" / "ils.csv", 464, 861)  # every capture's record
    report = validate_campaign(campaign)
    assert report.ok
    hit = _need(report, "rig.toml", "ils.range_nm", "cover 464-861 nm", "warning")
    assert "all 4 sampled" in hit.message and "ASTM G173-03" in hit.message
    assert "under half" in hit.message and "ils_coverage:cloudiness" in hit.message
    assert not [p for p in report.problems if "band needs" in p.message]  # 795-805 covered


def test_ils_record_short_of_a_band_is_a_row_warning(campaign):
    short = campaign.parent / "images" / "ils_short.csv"
    _write_ils(short, 350, 700)  # misses the 800 nm band
    _edit(
        campaign.parent / "captures.csv",
        "0.001,images/ils.csv\nC003",
        "0.001,images/ils_short.csv\nC003",
    )
    report = validate_campaign(campaign)
    hit = _need(report, "captures.csv", "line 3, column 'ils'", "ms800 band needs 795-805 nm")
    assert hit.severity == "warning" and "ils_range:ms800" in hit.message
    assert "350-700 nm" in hit.message and "795-805" in hit.fix
    assert _find(report, "rig.toml", "cameras.ms800.band_nm", "band needs") is None


def test_run_reports_what_validate_announced(campaign):
    """One run of the tiny campaign with a 464-861 nm ILS record and an RGB camera without
    gains: the run's qc says what validate said (the same rule, the same coverage)."""
    from phenofuse.config import PlantMaskParams
    from phenofuse.pipeline.runner import run_campaign

    _write_ils(campaign.parent / "images" / "ils.csv", 464, 861)
    _edit_rig(campaign, "rgb_left", channel_gains=None)
    _rgb_to_jpeg(campaign)
    res = run_campaign(campaign, workers=1, progress=False, report=False, only=["plant", "brf"])
    (first,) = [r for r in res.results if r.capture_id == "C001"]
    qc = {q["reason"]: q for q in first.qc}
    assert PlantMaskParams().rgb_rule(False) in qc["exr_on_digital_numbers:rgb_left"]["message"]
    assert "not physical" in qc["nonlinear_jpeg:rgb_left"]["message"]
    assert "share 0.714" in qc["ils_coverage:cloudiness"]["message"]
    traits = {t["trait"]: t for t in first.traits}
    assert "scaled_astm_g173_share=0.714" in traits["cloudiness_index"]["method"]
    assert "srgb_linearised" in traits["green_ratio"]["method"]


def test_band_overrides_must_name_a_band_of_the_rig(tmp_path):
    campaign = tiny_campaign(tmp_path / "c", n_captures=1, n_plots=1, seed=1)  # 800 nm only
    campaign.write_text(
        campaign.read_text() + "\n[traits]\nbands = { nir = 840 }\n[organs]\nred_band_nm = 668\n"
    )
    report = validate_campaign(campaign, check_images=False)
    where = {p.where: p for p in report.problems}
    assert (
        where["traits.bands.nir"].severity == "error" and "800" in where["traits.bands.nir"].message
    )
    assert where["organs.red_band_nm"].severity == "error"


# --------------------------------------------------------------------------------------
# Files rig.toml names, intrinsics against the field of view, the RGB camera by name
# --------------------------------------------------------------------------------------


def _edit_rig_top(campaign: Path, **values) -> None:
    import tomllib

    import tomli_w

    path = campaign.parent / "rig.toml"
    rig = tomllib.loads(path.read_text())
    rig.update(values)
    path.write_text(tomli_w.dumps(rig))


@pytest.mark.parametrize("key", ["ddtm", "response"])
def test_calibration_file_named_by_the_rig_must_exist(campaign, key):
    _edit_rig_top(campaign, **{key: "calibration/missing.json"})
    hit = _need(validate_campaign(campaign), "rig.toml", key, "does not exist", "error")
    assert f"phenofuse calibrate {key}" in hit.fix


def test_focal_length_contradicting_the_field_of_view(campaign):
    import tomllib

    cam = tomllib.loads((campaign.parent / "rig.toml").read_text())["cameras"]["rgb_left"]
    from_fov = cam["width"] / 2 / math.tan(math.radians(cam["hfov_deg"]) / 2)
    # a calibration gone wrong (the thesis' thermal camera: fx 1576 px where the lens gives 270)
    _edit_rig(campaign, "rgb_left", fx=5.8 * from_fov)
    report = validate_campaign(campaign)
    assert report.ok  # a warning: calibrated intrinsics may legitimately differ a little
    hit = _need(report, "rig.toml", "cameras.rgb_left.fx", "field of view", "warning")
    assert "hfov_deg" in hit.message and "calibration" in hit.fix
    # within a few per cent (lens distortion) it is not flagged
    _edit_rig(campaign, "rgb_left", fx=1.03 * from_fov)
    report = validate_campaign(campaign)
    assert _find(report, "rig.toml", "cameras.rgb_left.fx", "field of view") is None


def test_rgb_camera_is_chosen_by_name(campaign):
    _edit_rig_top(campaign, rgb="ms800")
    _one(campaign, "rig.toml", "", "rgb = 'ms800' is not an RGB camera")
    _edit_rig_top(campaign, rgb="rgb_right")
    assert validate_campaign(campaign).ok


def test_missing_miappe_fields_are_one_info_line(campaign):
    """Without [study], one info line names every mandatory MIAPPE field and its key; it is
    neither an error nor a warning (a run needs none of it)."""
    report = validate_campaign(campaign)
    (info,) = [p for p in report.problems if p.severity == "info" and p.where == "study"]
    for key in ("[study] institution", "[study] country", "[[study.people]] name"):
        assert key in info.message
    assert report.ok and not [p for p in report.warnings if p.where == "study"]
    text = campaign.read_text()
    campaign.write_text(
        text + '\n[study]\ninstitution = "ULiège"\ncountry = "BE"\nsite_name = "Gembloux"\n'
        'design_description = "RCBD"\nobservation_unit_description = "micro-plot"\n'
        'growth_facility_description = "field"\n[[study.people]]\nname = "A B"\n'
        '[study.factors.n_rate]\nname = "N"\n[[study.events]]\ntype = "fertilisation"\n'
        'date = 2021-03-01\nplots = ["P01", "P99"]\n'
    )
    report = validate_campaign(campaign)
    assert not [p for p in report.problems if p.severity == "info" and p.where == "study"]
    (factor,) = [p for p in report.warnings if p.where == "study.factors.n_rate"]
    assert "not a column" in factor.message and "treatment" in factor.fix
    (event,) = [p for p in report.warnings if p.where == "study.events[0].plots"]
    assert "P99" in event.message and "P01" not in event.message
