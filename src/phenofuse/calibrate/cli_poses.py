"""``phenofuse calibrate poses``: every slave camera's ``position_mm`` / ``rotation_deg``
relative to the master (docs/methods/calibration.md#rig-poses).

Two inputs:

* **target images** (default): simultaneous views of one planar target by the master and
  the slaves, named ``<view>_<camera>.<ext>`` (the simulator's
  ``calibration/disks/d1.20_ms550.tif``, ``calibration/chessboard/rgb_view_03_rgb_left.tif``):
  images that share ``<view>`` must be taken at the same instant. The heated-disk target
  (``--target disks``) is the one every camera sees, thermal included; a chessboard is not
  seen by a thermal camera. Each slave is fitted by
  :func:`phenofuse.calibrate.poses.fit_relative_pose`.
* ``--from-captures``: canopy captures listed in ``captures.csv`` manifests, with the
  distance of each capture (``distance_m`` column, or ``--distance ID=METRES``); key
  points matched between the master and each slave (:func:`match_capture`: SIFT guided by
  the intrinsics, ratio test, essential-matrix MAGSAC), pose fitted by
  :func:`phenofuse.calibrate.poses.fit_pose_from_matches`.

The intrinsics (``fx``, ``fy``, ``cx``, ``cy``, ``distortion``) are read from ``rig.toml``:
calibrate them first (``phenofuse calibrate intrinsics``). Only ``position_mm`` and
``rotation_deg`` of the calibrated slaves change; the file is written atomically after a
copy to a dated backup (:func:`phenofuse.calibrate.rigfile.write_rig_toml`). A slave whose
fit is refused stops the command (exit 2, nothing written) unless ``--keep-going``, which
writes the others and exits 1. :func:`poses_rig` is :func:`poses_files` on a rig already in
memory, without writing (``phenofuse calibrate all``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
import typer

from phenofuse.calibrate.cli_stereo import (
    ColsOpt,
    RowsOpt,
    SquareOpt,
    TargetOpt,
    make_target,
    resolve_images,
    view_key,
)
from phenofuse.calibrate.intrinsics import CalibrationError, refine_corners
from phenofuse.calibrate.poses import (
    MatchSet,
    PoseFitParams,
    PoseResult,
    fit_pose_from_matches,
    fit_relative_pose,
    rotation_angle_deg,
)
from phenofuse.calibrate.rigfile import (
    camera_table,
    load_rig_toml,
    read_target_image,
    write_rig_toml,
)
from phenofuse.calibrate.targets import ChessboardTarget, detect_target
from phenofuse.geometry import PinholeCamera, rotation_matrix

__all__ = [
    "PoseRun",
    "camera_of",
    "collect_views",
    "match_capture",
    "poses",
    "poses_files",
    "poses_from_captures",
    "poses_rig",
]


# ------------------------------------------------------------------------------ inputs
def camera_of(path: Path, names: Sequence[str]) -> str | None:
    """The camera an image belongs to: the longest name that its stem is or ends with
    (``_<name>``); None when none fits."""
    stem = path.stem
    for n in sorted(names, key=len, reverse=True):
        if stem == n or stem.endswith(f"_{n}"):
            return n
    return None


def collect_views(specs: Sequence[str | Path], names: Sequence[str]) -> dict[str, dict[str, Path]]:
    """Images of the named cameras by camera and view: ``{camera: {view: path}}``.

    Raises
    ------
    CalibrationError
        ``no_images`` when nothing matches, ``duplicate_view`` when two images of one
        camera share a view name.
    """
    out: dict[str, dict[str, Path]] = {}
    for f in resolve_images(specs):
        cam = camera_of(f, names)
        if cam is None:
            continue
        key = view_key(f, cam)
        views = out.setdefault(cam, {})
        if key in views:
            raise CalibrationError(
                "duplicate_view",
                f"{views[key].name} and {f.name} are both view {key!r} of {cam}: give one "
                f"folder or glob per series",
            )
        views[key] = f
    if not out:
        raise CalibrationError(
            "no_images",
            f"no image named <view>_<camera> for the cameras {', '.join(names)} in "
            f"{', '.join(map(str, specs))}",
        )
    return out


def _camera(name: str, table: dict, rig_path: Path) -> PinholeCamera:
    from phenofuse.config import CameraConfig

    try:
        cfg = CameraConfig.model_validate(table)
    except ValueError as exc:
        raise CalibrationError("bad_rig", f"{rig_path} [cameras.{name}]: {exc}") from exc
    return PinholeCamera.from_config(name, cfg)


def _detect(
    files: dict[str, Path],
    cam: PinholeCamera,
    kind: str,
    target,
    rig_path: Path,
) -> dict[str, np.ndarray | None]:
    """Key points of every view of one camera (None where the target is not found)."""
    polarity = "bright" if kind == "thermal" else "dark"
    out: dict[str, np.ndarray | None] = {}
    for view, path in files.items():
        img = read_target_image(path)
        h, w = img.shape[:2]
        if (w, h) != (cam.width, cam.height):
            raise CalibrationError(
                "size_mismatch",
                f"{path.name} is {w}x{h} px, {cam.name} in {rig_path.name} is "
                f"{cam.width}x{cam.height} px",
            )
        pts = detect_target(img, target, polarity)
        if pts is not None and isinstance(target, ChessboardTarget):
            pts = refine_corners(img, pts, target.pattern_size)
        out[view] = pts
    return out


def describe_target(target) -> str:
    """``chessboard 10 x 7 squares of 26 mm`` / ``disk target 3 x 4 disks of 40 mm``."""
    if isinstance(target, ChessboardTarget):
        return (
            f"chessboard {target.squares_x} x {target.squares_y} squares of {target.square_mm:g} mm"
        )
    return f"disk target {target.rows} x {target.cols} disks of {target.diameter_mm:g} mm"


# ------------------------------------------------------------------------------ runs
@dataclass
class PoseRun:
    """What ``calibrate poses`` did.

    Attributes
    ----------
    rig : dict
        The updated ``rig.toml`` content (refused slaves unchanged).
    master : str
        The reference camera.
    results : dict
        Slave -> :class:`~phenofuse.calibrate.poses.PoseResult`.
    fields : dict
        Slave -> the ``position_mm`` / ``rotation_deg`` written.
    previous : dict
        Slave -> its pose in the file before.
    refused : dict
        Slave -> why its fit was refused.
    skipped : dict
        Slave -> why it was not attempted (no images).
    written : bool
        rig.toml was rewritten.
    backup : Path or None
        Copy of the previous rig.toml.
    """

    rig: dict
    master: str
    results: dict[str, PoseResult] = field(default_factory=dict)
    fields: dict[str, dict] = field(default_factory=dict)
    previous: dict[str, dict] = field(default_factory=dict)
    refused: dict[str, str] = field(default_factory=dict)
    skipped: dict[str, str] = field(default_factory=dict)
    written: bool = False
    backup: Path | None = None
    notes: list[str] = field(default_factory=list)


def _finish(
    run: PoseRun, rig: dict, rig_path: Path, mtable: dict, keep_going: bool, write: bool
) -> PoseRun:
    """Fill the new poses into the rig dict and write it (unless refused / dry run)."""
    return _write(_fill(run, rig, mtable), rig_path, keep_going, write)


def _write(run: PoseRun, rig_path: Path, keep_going: bool, write: bool) -> PoseRun:
    """Write ``run.rig`` unless a slave was refused (and not ``keep_going``) or dry run."""
    if run.refused and not keep_going:
        return run
    if write and run.results:
        run.backup = write_rig_toml(rig_path, run.rig)
        run.written = True
    return run


def _fill(run: PoseRun, rig: dict, mtable: dict) -> PoseRun:
    """Fill the new poses into a copy of the rig dict (``run.rig``); nothing is written."""
    if not run.results and not run.refused:
        raise CalibrationError(
            "no_slave_images",
            "no slave to calibrate: " + "; ".join(f"{n}: {why}" for n, why in run.skipped.items()),
        )
    cams = dict(rig["cameras"])
    mpos = mtable.get("position_mm", [0.0, 0.0, 0.0])
    mrot = mtable.get("rotation_deg", [0.0, 0.0, 0.0])
    for name, res in run.results.items():
        f = res.rig_fields(mpos, mrot)
        f["position_sd_mm"] = [round(float(v), 4) for v in res.sigma_position_mm]
        f["rotation_sd_deg"] = [round(float(v), 5) for v in res.sigma_rotation_deg]
        run.previous[name] = {
            "position_mm": list(cams[name].get("position_mm", [0.0, 0.0, 0.0])),
            "rotation_deg": list(cams[name].get("rotation_deg", [0.0, 0.0, 0.0])),
        }
        run.fields[name] = f
        cams[name] = {**cams[name], **f}
    run.rig = {**rig, "cameras": cams}
    return run


def _rig_and_cameras(
    rig_path: Path, master: str | None, cameras: list[str] | None
) -> tuple[dict, str, dict, list[str]]:
    """rig.toml, the master's name and table, and the slaves to calibrate (each named camera
    checked to exist in rig.toml)."""
    return _cameras_of(load_rig_toml(rig_path), rig_path, master, cameras)


def _cameras_of(
    rig: dict, rig_path: Path, master: str | None, cameras: Sequence[str] | None
) -> tuple[dict, str, dict, list[str]]:
    """:func:`_rig_and_cameras` of a rig already in memory."""
    mname = master or rig.get("master", "ms800")
    mtable = camera_table(rig, mname, rig_path)
    for c in cameras or []:
        camera_table(rig, c, rig_path)
    wanted = [c for c in (cameras or list(rig.get("cameras", {}))) if c != mname]
    return rig, mname, mtable, wanted


def poses_files(
    images: Sequence[str | Path],
    rig_path: str | Path,
    target: Literal["chessboard", "disks"] = "chessboard",
    rows: int | None = None,
    cols: int | None = None,
    square_mm: float | None = None,
    master: str | None = None,
    cameras: Sequence[str] | None = None,
    params: PoseFitParams | None = None,
    keep_going: bool = False,
    write: bool = True,
) -> PoseRun:
    """Calibrate the slaves' poses from simultaneous target images and update ``rig.toml``.

    Parameters
    ----------
    images
        Files, folders or globs of every camera's images (``<view>_<camera>.<ext>``).
    rig_path
        The rig file (intrinsics read from it, poses written into it).
    target, rows, cols, square_mm
        The target (:func:`phenofuse.calibrate.cli_stereo.make_target`).
    master
        Reference camera (default: the rig's ``master``); poses are written relative to
        the rig frame through its pose in the file.
    cameras
        Slaves to calibrate (default: every other camera with images).
    params
        Acceptance rules (:class:`~phenofuse.calibrate.poses.PoseFitParams`).
    keep_going
        Write the accepted slaves even when some are refused.
    write
        Rewrite ``rig.toml`` (else dry run).

    Raises
    ------
    CalibrationError
        ``missing_rig``, ``unknown_camera``, ``no_images``, ``duplicate_view``,
        ``size_mismatch``, ``no_master_images``, ``unreadable``, ``blank_image``.
    """
    rig_path = Path(rig_path)
    run = poses_rig(
        load_rig_toml(rig_path), rig_path, images, target, rows, cols, square_mm, master,
        cameras, params,
    )  # fmt: skip
    return _write(run, rig_path, keep_going, write)


def poses_rig(
    rig: dict,
    rig_path: str | Path,
    images: Sequence[str | Path],
    target: Literal["chessboard", "disks"] = "chessboard",
    rows: int | None = None,
    cols: int | None = None,
    square_mm: float | None = None,
    master: str | None = None,
    cameras: Sequence[str] | None = None,
    params: PoseFitParams | None = None,
) -> PoseRun:
    """:func:`poses_files` on a rig already in memory; nothing is written.

    Parameters
    ----------
    rig
        The ``rig.toml`` content (intrinsics read from it; not modified: ``run.rig`` is a
        new dict with the accepted slaves' poses).
    rig_path
        The rig file's path, for the messages.
    images, target, rows, cols, square_mm, master, cameras, params
        As :func:`poses_files`.

    Returns
    -------
    PoseRun
        ``written`` False; ``refused`` names the slaves whose fit was refused.
    """
    rig_path = Path(rig_path)
    rig, mname, mtable, wanted = _cameras_of(rig, rig_path, master, cameras)
    views = collect_views(images, [mname, *wanted])
    if mname not in views:
        raise CalibrationError(
            "no_master_images",
            f"no image of the master {mname} (named <view>_{mname}) in "
            f"{', '.join(map(str, images))}",
        )
    tgt = make_target(target, rows, cols, square_mm)
    mcam = _camera(mname, mtable, rig_path)
    run = PoseRun(rig=rig, master=mname)
    mpts = _detect(views[mname], mcam, mtable.get("kind", "mono"), tgt, rig_path)
    if all(v is None for v in mpts.values()):
        raise CalibrationError(
            "target_not_found",
            f"the {describe_target(tgt)} is found in none of the {len(mpts)} images of the "
            f"master {mname}: check --target, --rows, --cols",
        )
    for name in wanted:
        table = rig["cameras"][name]
        if name not in views:
            why = "no images"
            if table.get("kind") == "thermal" and target == "chessboard":
                why += (
                    " (a thermal camera does not see a printed chessboard: use the "
                    "heated-disk target, --target disks)"
                )
            run.skipped[name] = why
            continue
        scam = _camera(name, table, rig_path)
        spts = _detect(views[name], scam, table.get("kind", "mono"), tgt, rig_path)
        try:
            run.results[name] = fit_relative_pose(
                tgt.object_points(), mpts, spts, mcam, scam, params
            )
        except CalibrationError as exc:
            run.refused[name] = str(exc)
    return _fill(run, rig, mtable)


# ------------------------------------------------------------------------------ captures
def _grey8(img: np.ndarray) -> np.ndarray:
    from phenofuse.calibrate.targets import to_uint8

    return to_uint8(img)


def match_capture(
    master_img: np.ndarray,
    slave_img: np.ndarray,
    master: PinholeCamera,
    slave: PinholeCamera,
    search_fraction: float = 0.12,
    ratio: float = 0.8,
    max_features: int = 4000,
    epipolar_px: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """SIFT matches master <-> slave, guided and checked by the rig's geometry.

    Each master key point is compared only with the slave key points within
    ``search_fraction`` x the slave's diagonal of where a slave at the master's centre
    would see it (``K_s K_m^-1``: the offset the unknown pose can cause, parallax plus a
    few tenths of a degree, stays within it); Lowe's ratio test and a mutual-best check
    among those candidates; then the essential matrix (``cv2.findEssentialMat``, MAGSAC,
    undistorted normalised coordinates) keeps the matches within ``epipolar_px`` of their
    epipolar line, whatever their depth.

    Returns
    -------
    tuple of numpy.ndarray
        N x 2 master and N x 2 slave positions (px, distorted images).
    """
    import cv2

    empty = (np.zeros((0, 2)), np.zeros((0, 2)))
    sift = cv2.SIFT_create(nfeatures=max_features)
    ka, da = sift.detectAndCompute(_grey8(master_img), None)
    kb, db = sift.detectAndCompute(_grey8(slave_img), None)
    if da is None or db is None or len(ka) < 8 or len(kb) < 8:
        return empty
    pa = np.float64([k.pt for k in ka])
    pb = np.float64([k.pt for k in kb])
    H0 = slave.K @ np.linalg.inv(master.K)
    guess = cv2.perspectiveTransform(pa.reshape(-1, 1, 2), H0).reshape(-1, 2)
    radius = search_fraction * float(np.hypot(slave.width, slave.height))
    near = np.linalg.norm(guess[:, None, :] - pb[None, :, :], axis=2) <= radius
    dist = np.sqrt(
        np.maximum((da**2).sum(1)[:, None] + (db**2).sum(1)[None, :] - 2.0 * da @ db.T, 0.0)
    )
    dist[~near] = np.inf
    if dist.shape[1] < 2:
        return empty
    order = np.argsort(dist, axis=1)[:, :2]
    rows = np.arange(len(pa))
    best, second = dist[rows, order[:, 0]], dist[rows, order[:, 1]]
    back = np.argmin(dist, axis=0)
    ok = np.isfinite(best) & (best < ratio * second) & (back[order[:, 0]] == rows)
    pm, ps = pa[ok], pb[order[ok, 0]]
    if len(pm) < 8:
        return empty
    nm = cv2.undistortPoints(pm.reshape(-1, 1, 2), master.K, master.dist).reshape(-1, 2)
    ns = cv2.undistortPoints(ps.reshape(-1, 1, 2), slave.K, slave.dist).reshape(-1, 2)
    focal = float(np.mean(np.diag(slave.K)[:2]))
    E, inl = cv2.findEssentialMat(nm, ns, np.eye(3), cv2.USAC_MAGSAC, 0.999, epipolar_px / focal)
    if E is None or inl is None:
        return empty
    keep = inl.ravel().astype(bool)
    return pm[keep], ps[keep]


def _parse_distances(items: Sequence[str]) -> dict[str, float]:
    out = {}
    for it in items:
        key, sep, val = it.partition("=")
        try:
            d = float(val)
        except ValueError:
            d = float("nan")
        if not sep or not key or not math.isfinite(d) or d <= 0:
            raise CalibrationError(
                "bad_distance", f"--distance {it!r}: expected CAPTURE_ID=METRES, e.g. C001=1.45"
            )
        out[key] = d
    return out


def poses_from_captures(
    manifests: Sequence[str | Path],
    rig_path: str | Path,
    distances: dict[str, float] | None = None,
    master: str | None = None,
    cameras: Sequence[str] | None = None,
    keep_going: bool = False,
    write: bool = True,
    min_captures: int = 2,
) -> PoseRun:
    """Calibrate the slaves' poses from canopy captures at several distances.

    Parameters
    ----------
    manifests
        ``captures.csv`` files (image paths relative to their folder); rows of kind
        ``panel`` are left out.
    rig_path
        The rig file.
    distances
        Capture id -> distance (m) from the master to the matched canopy; else the
        manifest's ``distance_m`` column. A capture without a distance is left out.
    master, cameras, keep_going, write
        As :func:`poses_files`.
    min_captures
        Fewest captures with enough matches per slave.

    Raises
    ------
    CalibrationError
        ``missing_rig``, ``unknown_camera``, ``no_captures``, ``unreadable``.
    """
    import pandas as pd

    rig_path = Path(rig_path)
    rig, mname, mtable, wanted = _rig_and_cameras(rig_path, master, cameras)
    distances = dict(distances or {})
    rows = []
    for mf in manifests:
        mf = Path(mf)
        if not mf.is_file():
            raise CalibrationError("no_captures", f"{mf}: captures.csv not found")
        df = pd.read_csv(mf, dtype=str).fillna("")
        for r in df.to_dict("records"):
            if r.get("kind", "") == "panel" or not r.get(mname):
                continue
            cid = r["capture_id"]
            d = distances.get(cid)
            if d is None and r.get("distance_m"):
                try:
                    d = float(r["distance_m"])
                except ValueError:
                    d = float("nan")
                if not (math.isfinite(d) and d > 0):
                    raise CalibrationError(
                        "bad_distance",
                        f"{mf}: capture {cid}: distance_m {r['distance_m']!r} is not a "
                        f"distance in m > 0",
                    )
            if d is None:
                continue
            rows.append((cid, d, {n: mf.parent / r[n] for n in [mname, *wanted] if r.get(n)}))
    if not rows:
        raise CalibrationError(
            "no_captures",
            f"no capture with a distance in {', '.join(map(str, manifests))}: add a "
            f"distance_m column or --distance CAPTURE_ID=METRES",
        )
    mcam = _camera(mname, mtable, rig_path)
    run = PoseRun(rig=rig, master=mname)
    images = {cid: read_target_image(paths[mname]) for cid, _, paths in rows}
    for name in wanted:
        table = rig["cameras"][name]
        scam = _camera(name, table, rig_path)
        sets = []
        for cid, d, paths in rows:
            if name not in paths:
                continue
            pm, ps = match_capture(images[cid], read_target_image(paths[name]), mcam, scam)
            sets.append(MatchSet(cid, pm, ps, d))
        if not sets:
            run.skipped[name] = "no images in the captures"
            continue
        try:
            run.results[name] = fit_pose_from_matches(sets, mcam, scam, min_captures=min_captures)
        except CalibrationError as exc:
            run.refused[name] = str(exc)
    return _finish(run, rig, rig_path, mtable, keep_going, write)


# ------------------------------------------------------------------------------ typer
def _report(run: PoseRun, rig_path: Path) -> None:
    typer.echo(f"poses relative to {run.master} (rig frame: p_rig = R p_cam + C)")
    if run.results:
        _table(run)
    plain = [n for n, why in run.skipped.items() if why == "no images"]
    if plain:
        typer.echo(f"not calibrated (no images): {', '.join(plain)}")
    for name, why in run.skipped.items():
        if name not in plain:
            typer.echo(f"not calibrated: {name}: {why}")
    for why in run.refused.values():
        typer.echo(f"REFUSED {why}")
    if run.written:
        kept = f" ({', '.join(run.refused)} unchanged)" if run.refused else ""
        typer.echo(f"wrote {rig_path}{kept} (previous file: {run.backup})")
    elif run.refused:
        typer.echo(f"{rig_path} not changed: fix the refused cameras or pass --keep-going")
    else:
        typer.echo(f"dry run: {rig_path} not changed")


def _table(run: PoseRun) -> None:
    head = (
        f"{'camera':<10} {'views':>5} {'master px':>9} {'slave px':>8} {'slave mm':>8} "
        f"{'sd mm':>6} {'sd deg':>6}  {'position_mm':<24} {'rotation_deg':<22} change"
    )
    typer.echo(head)
    for name, res in run.results.items():
        f, old = run.fields[name], run.previous[name]
        n_all = len(res.views) + len(res.dropped) + len(res.missing)
        moved = float(np.linalg.norm(np.subtract(f["position_mm"], old["position_mm"])))
        turned = rotation_angle_deg(
            rotation_matrix(f["rotation_deg"]) @ rotation_matrix(old["rotation_deg"]).T
        )
        typer.echo(
            f"{name:<10} {len(res.views):>2}/{n_all:<2} "
            f"{'-' if res.method == 'captures' else f'{res.rms_master_px:.3f}':>9} "
            f"{res.rms_slave_px:>8.3f} {res.rms_slave_mm:>8.3f} "
            f"{float(np.max(res.sigma_position_mm)):>6.2f} "
            f"{float(np.max(res.sigma_rotation_deg)):>6.3f}  "
            f"{' '.join(f'{v:7.2f}' for v in f['position_mm']):<24} "
            f"{' '.join(f'{v:6.3f}' for v in f['rotation_deg']):<22} "
            f"{moved:.1f} mm, {turned:.2f} deg"
        )
    typer.echo(
        "(views: used / all; px: RMS reprojection error of the joint fit; slave mm: the "
        "slave's error on the target (captures: the canopy); sd: largest formal standard "
        "deviation of a position / rotation component; change: against the pose in the file)"
    )
    for name, res in run.results.items():
        extra = []
        if res.dropped:
            extra.append(
                "dropped views " + ", ".join(f"{v} ({e:.2f} px)" for v, e in res.dropped.items())
            )
        if res.missing:
            extra.append("target not found in " + ", ".join(res.missing))
        if res.method == "target":
            extra.append(
                f"target {res.distance_range_m[0]:.2f}-{res.distance_range_m[1]:.2f} m; one "
                f"view alone: {res.single_view_spread_deg:.2f} deg, "
                f"{res.single_view_spread_mm:.1f} mm median deviation"
            )
        extra += res.notes
        typer.echo(f"  {name}: " + "; ".join(extra))


def poses(
    inputs: Annotated[
        list[Path],
        typer.Argument(
            help="Target images (files, folders, globs named <view>_<camera>) or, with "
            "--from-captures, captures.csv manifests",
            show_default=False,
        ),
    ],
    rig: Annotated[Path, typer.Option("--rig", help="rig.toml to update")],
    from_captures: Annotated[
        bool, typer.Option("--from-captures", help="Inputs are canopy captures, not target images")
    ] = False,
    target: TargetOpt = "chessboard",
    rows: RowsOpt = None,
    cols: ColsOpt = None,
    square_mm: SquareOpt = None,
    master: Annotated[
        str | None, typer.Option(help="Reference camera [default: the rig's master]")
    ] = None,
    camera: Annotated[
        list[str] | None, typer.Option("--camera", help="Slave to calibrate (repeat); default all")
    ] = None,
    distance: Annotated[
        list[str] | None,
        typer.Option("--distance", help="--from-captures: CAPTURE_ID=METRES (repeat)"),
    ] = None,
    min_views: Annotated[int, typer.Option(help="Fewest common views per slave")] = 4,
    max_rms_px: Annotated[float, typer.Option(help="Largest RMS reprojection error, px")] = 1.0,
    keep_going: Annotated[
        bool, typer.Option("--keep-going", help="Write the accepted slaves when some are refused")
    ] = False,
    write: Annotated[bool, typer.Option("--write/--dry-run", help="Rewrite rig.toml")] = True,
) -> None:
    """Calibrate every slave camera's position_mm / rotation_deg relative to the master.

    Simultaneous views of one target by the master and the slaves (the heated-disk plate
    facing the rig at several distances, --target disks), or canopy captures at several
    distances (--from-captures). Protocol and output: docs/calibration.md.
    """
    try:
        if from_captures:
            run = poses_from_captures(
                inputs, rig, _parse_distances(distance or []), master, camera, keep_going, write
            )
        else:
            p = PoseFitParams(min_views=min_views, max_rms_px=max_rms_px)
            run = poses_files(
                inputs,
                rig,
                target,
                rows,
                cols,
                square_mm,
                master,
                camera,
                p,
                keep_going,
                write,  # type: ignore[arg-type]
            )
    except CalibrationError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    _report(run, rig)
    if run.refused:
        raise typer.Exit(1 if run.written else 2)
