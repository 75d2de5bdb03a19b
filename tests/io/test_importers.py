"""``phenofuse.io.importers``: MicaSense folders to campaign folders, on copies of the real
RedEdge captures (``micasense_rededge_2017``, MIT, (c) 2017 MicaSense)."""

from __future__ import annotations

import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from phenofuse.cli import app
from phenofuse.config import RigConfig
from phenofuse.geometry import plane_homography, rig_cameras
from phenofuse.io.importers import ImportError_, import_micasense, parse_panel_reflectance

RHO = {475: 0.67, 560: 0.69, 668: 0.68, 840: 0.61, 717: 0.67}


@pytest.fixture(scope="module")
def source(shared_data) -> Path:
    return shared_data / "micasense_rededge_2017"


def _copy(source: Path, dst: Path, prefixes=("IMG_0000", "IMG_0001")) -> Path:
    dst.mkdir(parents=True, exist_ok=True)
    for prefix in prefixes:
        for f in source.glob(f"{prefix}_*.tif"):
            shutil.copy(f, dst / f.name)
    return dst


def test_parse_panel_reflectance():
    assert parse_panel_reflectance("475=0.67, 560=0.69,") == {475.0: 0.67, 560.0: 0.69}
    for bad in ("475", "475=x", "475=1.2", "-1=0.5", ""):
        with pytest.raises(ValueError):
            parse_panel_reflectance(bad)


def test_import_refuses_empty_folders_and_existing_campaigns(source, tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(ImportError_, match="no MicaSense capture"):
        import_micasense(tmp_path / "empty", tmp_path / "out")
    import_micasense(source, tmp_path / "out", RHO, validate=False)
    with pytest.raises(ImportError_, match="exists"):
        import_micasense(source, tmp_path / "out", RHO)
    import_micasense(source, tmp_path / "out", RHO, overwrite=True, validate=False)


def test_without_panel_reflectance_no_panel_toml(source, tmp_path):
    report = import_micasense(source, tmp_path / "c", None, validate=False)
    assert report.panel_captures == {"IMG_0000": "RP02-1603036-SC"}
    assert not (tmp_path / "c" / "panel.toml").exists()
    assert any("--panel-reflectance" in line for line in report.missing)
    report = import_micasense(source, tmp_path / "d", {475: 0.67}, validate=False)
    assert any("ms560" in line and "none given" in line for line in report.missing)


def test_flight_without_panel_and_repeated_names(source, tmp_path):
    """Two folders with the same file names: ids are prefixed by their folders; without a
    panel capture the missing irradiance and ground elevation are said; images copied."""
    src = tmp_path / "src"
    _copy(source, src / "0000SET" / "000", ("IMG_0001",))
    _copy(source, src / "0001SET" / "000", ("IMG_0001",))
    report = import_micasense(src, tmp_path / "c", RHO, copy_images=True, validate=False)
    assert report.captures == ["0000SET_000_IMG_0001", "0001SET_000_IMG_0001"]
    assert report.panel_captures == {}
    text = " ".join(report.missing)
    assert "no QR code of a MicaSense panel" in text and "elevation" in text
    assert (tmp_path / "c" / "images" / "0001SET_000_IMG_0001_ms840.tif").is_file()
    rows = (tmp_path / "c" / "captures.csv").read_text()
    assert "images/0000SET_000_IMG_0001_ms475.tif" in rows


def _with_rig_relatives(path: Path, angles: tuple[float, float, float]) -> None:
    """Write ``Camera:RigRelatives`` into the file's XMP packet in place (the packet's padding
    absorbs it: no offset of the TIFF changes)."""
    data = path.read_bytes()
    anchor = b"</Camera:RigCameraIndex>"
    element = (
        b"<Camera:RigRelatives>%s</Camera:RigRelatives>"
        % ",".join(f"{a:.6f}" for a in angles).encode()
    )
    i = data.index(anchor) + len(anchor)
    end = data.index(b"<?xpacket end")
    assert data[end - len(element) - 1 : end - 1].strip() == b""  # enough padding
    patched = data[:i] + element + data[i : end - len(element) - 1] + data[end - 1 :]
    assert len(patched) == len(data)
    path.write_bytes(patched)


def _micasense_homography(cam_s, cam_m, rel_s, rel_m) -> np.ndarray:
    """MicaSense's band-to-reference homography (``Image.get_homography``, no translation):
    ``K_ref · R_refᵀ · R · K⁻¹`` with ``R = Rx·Ry·Rz`` of the RigRelatives (deg)."""

    def rot(a):
        x, y, z = np.radians(a)
        rx = np.array([[1, 0, 0], [0, np.cos(x), -np.sin(x)], [0, np.sin(x), np.cos(x)]])
        ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
        rz = np.array([[np.cos(z), -np.sin(z), 0], [np.sin(z), np.cos(z), 0], [0, 0, 1]])
        return rx @ ry @ rz

    H = cam_m.K @ rot(rel_m).T @ rot(rel_s) @ np.linalg.inv(cam_s.K)
    return H / H[2, 2]


def test_rig_relatives_become_poses_with_micasense_geometry(source, tmp_path):
    """With RigRelatives in the metadata, rig.toml's rotations make phenofuse's plane
    homography at infinity equal to the homography MicaSense builds from them."""
    src = _copy(source, tmp_path / "src")
    relatives = {
        1: (0.31, -0.42, 0.12),
        2: (-0.25, 0.18, -0.07),
        3: (0.11, 0.36, 0.2),
        4: (0.05, -0.03, 0.02),  # the reference need not be exactly 0
        5: (-0.4, -0.21, -0.15),
    }
    for f in src.glob("*.tif"):
        _with_rig_relatives(f, relatives[int(f.stem.rsplit("_", 1)[1])])
    report = import_micasense(src, tmp_path / "c", RHO, validate=False)
    assert report.poses_calibrated
    assert not any("RigRelatives" in line for line in report.missing)
    rig = RigConfig.load(tmp_path / "c" / "rig.toml")
    cams = rig_cameras(rig)
    band_of = {"ms475": 1, "ms560": 2, "ms668": 3, "ms840": 4, "ms717": 5}
    assert rig.cameras["ms840"].rotation_deg == pytest.approx([0.0, 0.0, 0.0], abs=1e-9)
    for name, band in band_of.items():
        ours = plane_homography(cams[name], cams["ms840"], 1.0e9)
        theirs = _micasense_homography(cams[name], cams["ms840"], relatives[band], relatives[4])
        np.testing.assert_allclose(ours, theirs, rtol=1e-6, atol=1e-8)
    campaign = tomllib.loads((tmp_path / "c" / "campaign.toml").read_text())
    assert "plausibility" not in campaign["registration"]  # the poses are calibrated


def test_cli_import_prints_what_is_missing(source, tmp_path):
    result = CliRunner().invoke(
        app, ["import", "micasense", str(source), "--out", str(tmp_path / "c")]
    )
    assert result.exit_code == 0, result.output
    flat = " ".join(result.output.split())
    assert "2 captures (1 panel: RP02-1603036-SC)" in flat
    assert "not filled in from the metadata" in flat and "--panel-reflectance" in flat
    bad = CliRunner().invoke(
        app,
        [
            "import",
            "micasense",
            str(source),
            "--out",
            str(tmp_path / "e"),
            "--panel-reflectance",
            "475",
        ],
    )
    assert bad.exit_code == 2 and "NM=R" in " ".join(bad.output.split())
