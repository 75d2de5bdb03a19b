"""``phenofuse calibrate poses``: slave poses relative to the master from simultaneous views.

Data: the simulator's ``--preset calibration`` (quarter resolution: multispectral 320 x 256,
RGB 640 x 512, thermal 160 x 120) reduced to keep the render near 40 s on 2 cores: the
heated-disk target (fronto-parallel, seen by all nine cameras at once) at 7 distances
between 1.0 and 2.2 m, and 6 chessboard views of the stereo pair (one ray per pixel).
The preset's multispectral chessboards are not used: each multispectral camera gets its
own board poses there, so no view is shared with the master. Truth: the rig the images
were rendered with (``truth/calibration.json``); the test rig has every pose set to 0,
as a hand-built rig whose poses are unknown, with the true intrinsics.
"""

from __future__ import annotations

import json
import shutil
import tomllib

import numpy as np
import pytest
import tomli_w
import typer
from typer.testing import CliRunner

from phenofuse.calibrate.cli_poses import collect_views, poses, poses_files
from phenofuse.calibrate.intrinsics import CalibrationError
from phenofuse.calibrate.poses import (
    average_rotations,
    fit_relative_pose,
    rig_pose,
    rotation_angle_deg,
)
from phenofuse.config import RigConfig
from phenofuse.geometry import PinholeCamera, relative_pose, rotation_matrix, rotation_to_deg

SLAVES = ("rgb_left", "rgb_right", "ms490", "ms550", "ms680", "ms720", "ms900", "thermal")
DISTANCES = [1.0, 1.1, 1.25, 1.4, 1.6, 1.8, 2.2]


def _app() -> typer.Typer:
    app = typer.Typer()
    app.command("poses")(poses)

    @app.callback()
    def main() -> None:
        """calibrate"""

    return app


def _invoke(*args: str):
    return CliRunner().invoke(_app(), ["poses", *map(str, args)])


@pytest.fixture(scope="module")
def calib_set(tmp_path_factory):
    from phenofuse.simulate import simulate_campaign

    root = tmp_path_factory.mktemp("poses")
    simulate_campaign(
        root,
        preset="calibration",
        seed=0,
        calibration__chessboard_cameras=["rgb_left", "rgb_right"],
        calibration__chessboard_views=6,
        calibration__chessboard_supersample={"ms": 1, "rgb": 1},
        calibration__disk_distances_m=DISTANCES,
        calibration__response_exposures=3,
        calibration__disk_tilted_views=0,  # the thermal series and the grey card: not used
        calibration__grey_card_views=0,
    )
    truth = json.loads((root / "truth" / "calibration.json").read_text())["rig"]
    return root, truth


def _zero_rig(root, tmp_path, keep=("ms800",)):
    """A copy of the simulated rig.toml with every pose but ``keep`` set to 0."""
    rig = tomllib.loads((root / "rig.toml").read_text())
    for name, cam in rig["cameras"].items():
        if name not in keep:
            cam["position_mm"] = [0.0, 0.0, 0.0]
            cam["rotation_deg"] = [0.0, 0.0, 0.0]
    path = tmp_path / "rig.toml"
    path.write_bytes(tomli_w.dumps(rig).encode())
    return path


def _errors(cam: dict, true: dict) -> tuple[float, float]:
    """Position error (mm) and rotation error (deg) of a rig.toml camera table."""
    pos = float(np.linalg.norm(np.subtract(cam["position_mm"], true["position_mm"])))
    rot = rotation_angle_deg(
        rotation_matrix(cam["rotation_deg"]) @ rotation_matrix(true["rotation_deg"]).T
    )
    return pos, rot


# ------------------------------------------------------------------------------ pure
def test_rotation_average_is_robust_and_rig_pose_inverts_relative_pose():
    rng = np.random.default_rng(3)
    R0 = rotation_matrix([0.3, -0.2, 0.5])
    Rs = [rotation_matrix(rng.normal(0, 0.02, 3)) @ R0 for _ in range(9)]
    Rs.append(rotation_matrix([20.0, 0.0, 0.0]) @ R0)  # one grossly wrong view
    # the L1 mean stays within the noise (0.02 deg per axis); the chordal L2 mean would be
    # pulled ~2 deg by the outlier (20 deg / 10)
    assert rotation_angle_deg(average_rotations(Rs) @ R0.T) < 0.05
    u, _, vt = np.linalg.svd(np.sum(Rs, axis=0))
    assert rotation_angle_deg(u @ vt @ R0.T) > 1.0
    # rig_pose(master pose, relative pose) gives back the slave that relative_pose measured
    K = np.array([[400.0, 0, 160], [0, 400, 128], [0, 0, 1]])
    m = PinholeCamera("m", 320, 256, K, np.zeros(5), rotation_matrix([1, -2, 3]), np.ones(3))
    s = PinholeCamera("s", 320, 256, K, np.zeros(5), rotation_matrix([0, 1, 2]), np.zeros(3))
    R, t = relative_pose(s, m)
    R_s, C_s = rig_pose(m.R, m.C, R, t)
    assert np.allclose(R_s, s.R, atol=1e-12) and np.allclose(C_s, s.C, atol=1e-12)


# ------------------------------------------------------------------------------ target
@pytest.mark.slow
def test_disk_target_recovers_every_slave_pose(calib_set, tmp_path):
    root, truth = calib_set
    rig = _zero_rig(root, tmp_path)
    before = rig.read_text()
    res = _invoke(root / "calibration" / "disks", "--target", "disks", "--rig", rig)
    print(res.output)
    assert res.exit_code == 0, res.output
    assert (tmp_path / "rig.toml.bak").read_text() == before
    after = tomllib.loads(rig.read_text())
    RigConfig.model_validate(after)
    for name in SLAVES:
        assert f"\n{name} " in res.output  # one table row per slave
        cam, true = after["cameras"][name], truth["cameras"][name]
        pos, rot = _errors(cam, true)
        print(f"{name}: position error {pos:.2f} mm, rotation error {rot:.3f} deg")
        # bars: 1 mm and 0.1 deg. The disk centroids are found to 0.07-0.19 px RMS; the
        # joint fit's formal standard deviation on this set is <= 0.3 mm laterally,
        # <= 0.6 mm along the axis and <= 0.03 deg (thermal, 7 views of 7, 12 disks of
        # 5-11 px each), so the bars are 2-4 sd of the worst camera. Measured: <= 0.61 mm
        # (ms680, along the axis), <= 0.045 deg (thermal). A sign or frame error gives tens
        # of mm / tenths of a degree.
        assert pos < 1.0, (name, pos)
        assert rot < 0.1, (name, rot)
        # only the pose keys change, their standard deviations written beside them
        pose_keys = ("position_mm", "rotation_deg", "position_sd_mm", "rotation_sd_deg")
        rest = {k: v for k, v in cam.items() if k not in pose_keys}
        assert rest == {k: v for k, v in truth["cameras"][name].items() if k not in pose_keys}
        assert max(cam["position_sd_mm"]) < 1.0 and max(cam["rotation_sd_deg"]) < 0.1
    assert after["cameras"]["ms800"] == tomllib.loads(before)["cameras"]["ms800"]


@pytest.mark.slow
def test_joint_fit_beats_one_view_and_reports_residuals(calib_set):
    """Per view, two independent PnP solutions of the small fronto-parallel plate err by about
    a degree (its tilt trades against its position); the joint fit shares the plate's pose
    between the cameras and is 1-2 orders better."""
    root, truth = calib_set
    run = poses_files([root / "calibration" / "disks"], root / "rig.toml", "disks", write=False)
    assert not run.refused and not run.written
    assert set(run.results) == set(SLAVES)
    cams = {
        n: PinholeCamera.from_config(n, c)
        for n, c in RigConfig.model_validate(truth).cameras.items()
    }
    for name, r in run.results.items():
        R_true, _ = relative_pose(cams[name], cams["ms800"])
        err = rotation_angle_deg(r.R @ R_true.T)
        assert r.single_view_spread_deg > 5 * max(err, 0.02), (name, r.single_view_spread_deg)
        # residuals at the key-point noise (0.07-0.19 px), far below the 1 px refusal bar
        assert r.rms_master_px < 0.3 and r.rms_slave_px < 0.3, name
        # mm on the target = px x distance / focal: 0.1 px at 1-2 m on a 460 px focal
        assert 0.05 < r.rms_slave_mm < 1.0, (name, r.rms_slave_mm)
        assert r.distance_range_m[0] == pytest.approx(1.0, abs=0.1)


@pytest.mark.slow
def test_chessboard_views_give_the_stereo_pair(calib_set, tmp_path):
    """Chessboard route, with rgb_left as the reference: rgb_right's rig pose follows from
    rgb_left's pose in the file (kept at its true value) and the fitted relative pose."""
    root, truth = calib_set
    rig = _zero_rig(root, tmp_path, keep=("ms800", "rgb_left"))
    res = _invoke(
        root / "calibration" / "chessboard",
        "--rig",
        rig,
        "--master",
        "rgb_left",
        "--camera",
        "rgb_right",
        "--square-mm",
        "26",
    )
    print(res.output)
    assert res.exit_code == 0, res.output
    assert "poses relative to rgb_left" in res.output
    cam = tomllib.loads(rig.read_text())["cameras"]["rgb_right"]
    pos, rot = _errors(cam, truth["cameras"]["rgb_right"])
    print(f"rgb_right: position error {pos:.2f} mm, rotation error {rot:.3f} deg")
    # same bars as the disks: 54 corners x 6 tilted views at 0.55-1.3 m
    assert pos < 1.0 and rot < 0.1, (pos, rot)
    # a thermal camera has no chessboard images: named, with the target it needs
    res = _invoke(
        root / "calibration" / "chessboard",
        "--rig",
        rig,
        "--master",
        "rgb_left",
        "--camera",
        "thermal",
    )
    assert res.exit_code == 2 and "no_slave_images" in res.output
    assert "thermal: no images (a thermal camera does not see a printed chessboard" in res.output
    # ms800, the rig's master, shot no chessboard in this set
    res = _invoke(root / "calibration" / "chessboard", "--rig", rig, "--camera", "rgb_right")
    assert res.exit_code == 2 and "no_master_images" in res.output


# ------------------------------------------------------------------------------ refusals
def _subset(root, tmp_path, names, rename=None):
    """Copy some disk images into a folder, optionally renaming views."""
    out = tmp_path / "subset"
    out.mkdir(exist_ok=True)
    for p in (root / "calibration" / "disks").iterdir():
        cam = next((n for n in names if p.stem.endswith(f"_{n}")), None)
        if cam is None:
            continue
        view = p.stem[: -len(cam) - 1]
        if rename:
            view = rename(cam, view)
            if view is None:
                continue
        shutil.copy(p, out / f"{view}_{cam}{p.suffix}")
    return out


@pytest.mark.slow
def test_refusals_leave_the_rig_unchanged(calib_set, tmp_path):
    root, _ = calib_set
    rig = _zero_rig(root, tmp_path)
    before = rig.read_text()
    # too few common views: 3 distances of 7
    few = _subset(root, tmp_path, ["ms800", "ms550"], lambda c, v: v if v < "d1.3" else None)
    res = _invoke(few, "--target", "disks", "--rig", rig)
    print(res.output)
    assert res.exit_code == 2, res.output
    assert "REFUSED too_few_views: ms550" in res.output and "3 views, 4 needed" in res.output
    assert rig.read_text() == before and not (tmp_path / "rig.toml.bak").exists()
    # views named alike but not simultaneous: the slave's views permuted (fixed permutation)
    keys = [f"d{d:.2f}" for d in DISTANCES]
    perm = dict(zip(keys, [keys[i] for i in (2, 4, 3, 6, 5, 0, 1)], strict=True))
    shutil.rmtree(tmp_path / "subset")
    mixed = _subset(root, tmp_path, ["ms800", "ms900"], lambda c, v: perm[v] if c == "ms900" else v)
    res = _invoke(mixed, "--target", "disks", "--rig", rig)
    print(res.output)
    assert res.exit_code == 2 and "REFUSED implausible_residual: ms900" in res.output
    assert "not simultaneous" in res.output
    assert rig.read_text() == before


@pytest.mark.slow
def test_one_view_repeated_is_ill_conditioned_and_keep_going(calib_set, tmp_path):
    root, _ = calib_set
    rig = _zero_rig(root, tmp_path)
    # the same pair of images under 5 view names: enough views, no information on the
    # split between rotation and translation
    one = tmp_path / "one"
    one.mkdir()
    for k in range(5):
        for cam in ("ms800", "ms720"):
            shutil.copy(
                root / "calibration" / "disks" / f"d1.40_{cam}.tif", one / f"v{k}_{cam}.tif"
            )
    res = _invoke(one, "--target", "disks", "--rig", rig)
    print(res.output)
    assert res.exit_code == 2 and "REFUSED ill_conditioned: ms720" in res.output
    # --keep-going writes the slaves that pass and exits 1; the refused one is unchanged
    for cam in ("ms800", "ms490"):
        for d in DISTANCES:
            shutil.copy(
                root / "calibration" / "disks" / f"d{d:.2f}_{cam}.tif", one / f"d{d:.2f}_{cam}.tif"
            )
    res = _invoke(one, "--target", "disks", "--rig", rig, "--keep-going")
    print(res.output)
    assert res.exit_code == 1, res.output
    after = tomllib.loads(rig.read_text())
    assert after["cameras"]["ms720"]["position_mm"] == [0.0, 0.0, 0.0]
    assert after["cameras"]["ms490"]["position_mm"][0] == pytest.approx(-35.0, abs=1.0)
    assert "(ms720 unchanged)" in res.output


@pytest.mark.slow
def test_input_errors_are_typed(calib_set, tmp_path):
    root, _ = calib_set
    rig = _zero_rig(root, tmp_path)
    with pytest.raises(CalibrationError) as exc:
        poses_files([root / "calibration" / "disks"], rig, "disks", cameras=["ms999"])
    assert exc.value.reason == "unknown_camera"
    with pytest.raises(CalibrationError) as exc:
        collect_views([tmp_path / "nothing_*.tif"], ["ms800"])
    assert exc.value.reason == "no_images"
    no_master = _subset(root, tmp_path, ["ms550"])
    res = _invoke(no_master, "--target", "disks", "--rig", rig)
    assert res.exit_code == 2 and "no_master_images" in res.output


def test_fit_refuses_too_few_views_without_images():
    K = np.array([[460.0, 0, 159.5], [0, 460, 127.5], [0, 0, 1]])
    cam = PinholeCamera("ms550", 320, 256, K, np.zeros(5), np.eye(3), np.zeros(3))
    obj = np.zeros((12, 3))
    with pytest.raises(CalibrationError) as exc:
        fit_relative_pose(obj, {"a": np.zeros((12, 2)), "b": None}, {"a": None}, cam, cam)
    assert exc.value.reason == "too_few_views" and "0 views" in str(exc.value)


# ------------------------------------------------------------------------------ captures
@pytest.fixture(scope="module")
def captures(tmp_path_factory):
    """Three synthetic captures (register.synthetic, quarter resolution 320 x 256) of a
    textured ground with low boxes (1-5 cm) at 1.1, 1.6 and 2.3 m, the slaves posed as in
    its DEFAULT_LAYOUT (ms900 40 mm beside the master, rgb_left 70 / 45 / 5 mm away, both
    turned by 0.3-0.7 deg), listed in a captures.csv with their distance; the rig.toml has
    the true intrinsics and no poses."""
    import tifffile

    from phenofuse.register import canopy_distance
    from phenofuse.register.synthetic import make_scene, synthetic_capture
    from phenofuse.simulate.rig import thesis_rig_dict

    root = tmp_path_factory.mktemp("captures")
    slaves = ["ms490", "ms900", "rgb_left"]
    rows, cams = [], None
    for k, ground in enumerate((1.1, 1.6, 2.3)):
        scene = make_scene(k, ground_depth=ground, heights=(0.01, 0.05))
        cap = synthetic_capture(scale=0.25, seed=k, slaves=slaves, scene=scene)
        cams = cap.cameras
        row = {"capture_id": f"C{k}", "plot_id": "", "time": "", "kind": "plot"}
        for n, img in cap.images.items():
            tifffile.imwrite(root / f"C{k}_{n}.tif", img)
            row[n] = f"C{k}_{n}.tif"
        row["distance_m"] = round(canopy_distance(cap.depth), 4)
        rows.append(row)
    import pandas as pd

    pd.DataFrame(rows).to_csv(root / "captures.csv", index=False)
    rig = thesis_rig_dict(0.25, sensors=["ms800", *slaves])
    for n, cam in cams.items():
        t = rig["cameras"][n]
        t.update(width=cam.width, height=cam.height, fx=float(cam.K[0, 0]), fy=float(cam.K[1, 1]))
        t.update(cx=float(cam.K[0, 2]), cy=float(cam.K[1, 2]), position_mm=[0.0, 0.0, 0.0])
        t.update(rotation_deg=[0.0, 0.0, 0.0])
        t.pop("hfov_deg", None), t.pop("vfov_deg", None)
    (root / "rig.toml").write_bytes(tomli_w.dumps(rig).encode())
    return root, cams


@pytest.mark.slow
def test_from_captures_recovers_the_pose_of_matched_slaves(captures, tmp_path):
    root, cams = captures
    rig = tmp_path / "rig.toml"
    shutil.copy(root / "rig.toml", rig)
    res = _invoke("--from-captures", root / "captures.csv", "--rig", rig, "--keep-going")
    print(res.output)
    # ms490 finds too few matches with the 800-nm master on these renders (cross-band
    # texture): refused and named, the others written, exit 1
    assert res.exit_code == 1, res.output
    assert "REFUSED too_few_views: ms490" in res.output and "(ms490 unchanged)" in res.output
    after = tomllib.loads(rig.read_text())["cameras"]
    for name in ("ms900", "rgb_left"):
        true = {
            "position_mm": list(cams[name].C * 1000.0),
            "rotation_deg": list(rotation_to_deg(cams[name].R)),
        }
        pos, rot = _errors(after[name], true)
        print(f"{name}: position error {pos:.2f} mm, rotation error {rot:.3f} deg")
        # bars 2 mm and 0.1 deg: the fit's formal sd is <= 0.6 mm and 0.02 deg on 80-730
        # matches per capture (0.3 px RMS); the boxes (1-5 cm) make the given distances
        # (median depth of the scene) differ from the matched points' by ~1 %, which
        # scales the position by as much (40-80 mm baselines). Measured 1.1 / 1.3 mm,
        # 0.024 / 0.053 deg. A zero pose is 40-80 mm and 0.3-0.7 deg off.
        assert pos < 2.0, (name, pos)
        assert rot < 0.1, (name, rot)
    # one distance for every capture: the translation cannot be told from the rotation
    res = _invoke(
        "--from-captures",
        root / "captures.csv",
        "--rig",
        rig,
        "--camera",
        "ms900",
        "--distance",
        "C0=1.5",
        "--distance",
        "C1=1.5",
        "--distance",
        "C2=1.5",
    )
    assert res.exit_code == 2 and "REFUSED ill_conditioned: ms900" in res.output, res.output
    res = _invoke("--from-captures", root / "captures.csv", "--rig", rig, "--distance", "C0")
    assert res.exit_code == 2 and "bad_distance" in res.output
