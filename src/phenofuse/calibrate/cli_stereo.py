"""``phenofuse calibrate intrinsics`` and ``phenofuse calibrate stereo``
(docs/methods/calibration.md).

Both commands read target images (chessboard or heated-disk plate), calibrate with
:mod:`phenofuse.calibrate.intrinsics`, print the mean reprojection error per camera and
per image and name the rejected images (``intrinsics`` also those its robust second pass
dropped), and write the result into ``rig.toml``:

* ``intrinsics``: ``width``, ``height``, ``fx``, ``fy``, ``cx``, ``cy``, ``distortion`` of
  ``[cameras.NAME]`` (and ``hfov_deg`` / ``vfov_deg`` when the file gives them, recomputed
  from the new focal lengths);
* ``stereo``: the same keys for both cameras of ``[stereo]`` plus the right camera's
  ``position_mm`` / ``rotation_deg`` (from the left camera's pose in the file and the
  calibrated left -> right pose).

Every other key of the file is kept (comments are not: the file is re-serialised). The file
is written atomically with ``tomli_w`` after the old one is copied to a dated backup
(:func:`phenofuse.calibrate.rigfile.write_rig_toml`); ``--dry-run`` prints without writing.

Image naming: a folder or glob may hold the images of several cameras, as the simulator's
``--preset calibration`` writes them (``calibration/chessboard/rgb_view_03_rgb_left.tif``);
images whose stem ends with ``_<camera>`` are then kept. Stereo pairs are matched by the
stem with the camera name removed (``rgb_view_03``).

The ``*_files`` functions are the pure-ish entry points (read files, calibrate, return
results; they write only when asked); :func:`intrinsics_rig` and :func:`stereo_rig` do the
same on a rig already in memory and never write (``phenofuse calibrate all`` chains them);
the Typer commands print and set the exit status (2 on bad input, with the error's
``reason``).
"""

from __future__ import annotations

import glob as globmod
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
import typer

from phenofuse.calibrate.intrinsics import (
    CalibrationError,
    IntrinsicsResult,
    StereoCalibrationResult,
    calibrate_intrinsics,
    calibrate_stereo,
)
from phenofuse.calibrate.rigfile import (
    camera_table,
    load_rig_toml,
    read_target_image,
    write_rig_toml,
)
from phenofuse.calibrate.targets import ChessboardTarget, DiskTarget, Target

IMAGE_SUFFIXES = (".tif", ".tiff", ".png", ".jpg", ".jpeg", ".bmp")


# ------------------------------------------------------------------------------ inputs
def resolve_images(specs: Sequence[str | Path], camera: str | None = None) -> list[Path]:
    """Image files named by files, folders or glob patterns, sorted, without duplicates.

    Parameters
    ----------
    specs
        Files, folders (their images, not recursive) or glob patterns.
    camera
        When the images found belong to several cameras, keep those whose stem ends with
        ``_<camera>`` (or is ``<camera>``); when none does, keep all.

    Raises
    ------
    CalibrationError
        ``no_images`` when nothing matches.
    """
    found: list[Path] = []
    for spec in specs:
        p = Path(spec)
        if p.is_dir():
            found += [f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES]
        elif p.is_file():
            found.append(p)
        else:
            found += [
                Path(f) for f in globmod.glob(str(spec)) if Path(f).suffix.lower() in IMAGE_SUFFIXES
            ]
    files = sorted({f.resolve() for f in found})
    if camera:
        own = [f for f in files if f.stem == camera or f.stem.endswith(f"_{camera}")]
        if own:
            files = own
    if not files:
        raise CalibrationError(
            "no_images", f"no image found in {', '.join(map(str, specs)) or 'nothing'}"
        )
    return files


def view_key(path: Path, camera: str) -> str:
    """Stem of an image without its camera name (``rgb_view_03_rgb_left`` -> ``rgb_view_03``)."""
    stem = path.stem
    for token in (f"_{camera}", camera):
        if stem.endswith(token) and len(stem) > len(token):
            return stem[: -len(token)].rstrip("_-")
    return stem


def pair_images(
    left: Sequence[Path], right: Sequence[Path], left_name: str, right_name: str
) -> list[tuple[str, Path, Path]]:
    """Match left and right images by view key.

    Raises
    ------
    CalibrationError
        ``missing_image`` when a view has only one of its two images.
    """
    lk = {view_key(p, left_name): p for p in left}
    rk = {view_key(p, right_name): p for p in right}
    only_l, only_r = sorted(set(lk) - set(rk)), sorted(set(rk) - set(lk))
    if only_l or only_r:
        parts = []
        if only_l:
            parts.append(f"no right image for {', '.join(lk[k].name for k in only_l)}")
        if only_r:
            parts.append(f"no left image for {', '.join(rk[k].name for k in only_r)}")
        raise CalibrationError("missing_image", "; ".join(parts))
    return [(k, lk[k], rk[k]) for k in sorted(lk)]


def make_target(
    target: Literal["chessboard", "disks"],
    rows: int | None = None,
    cols: int | None = None,
    square_mm: float | None = None,
) -> Target:
    """The calibration target: a chessboard of ``cols x rows`` squares of ``square_mm``
    (default 10 x 7, 26 mm) or the disk plate with ``rows x cols`` disks (default 3 x 4,
    ``square_mm`` = disk diameter and gap, default 40 mm)."""
    if target == "chessboard":
        return ChessboardTarget(cols or 10, rows or 7, square_mm or 26.0)
    if target == "disks":
        size = square_mm or 40.0
        return DiskTarget(rows or 3, cols or 4, size, size)
    raise CalibrationError("bad_target", f"target must be chessboard or disks, got {target!r}")


# ------------------------------------------------------------------------------ checks
#: Largest change of the stereo baseline from rig.toml's accepted without ``--force``.
MAX_BASELINE_CHANGE = 0.02
#: Share of the views whose board rows run up-down above which swapped options are likely.
PORTRAIT_SHARE = 0.75


def orientation_note(res: IntrinsicsResult, target: Target) -> str:
    """A warning when the target's rows run up-down in most images (swapped --rows /
    --cols, or a board held in portrait), else ``""``.

    The calibration itself is unaffected: OpenCV finds the transposed grid and numbers it
    along the board's other side, which is the same set of points turned by 90° in the
    board's plane (preset, rgb pair with --rows 10 --cols 7: baseline 49.97 mm, fx 786.06
    as with the right options). What it tells is that the options do not describe the
    board, so the next command (or the next board) may not be found.
    """
    board = isinstance(target, ChessboardTarget)
    if board:
        per_row, rows = target.pattern_size
        along, across, unit = target.squares_x, target.squares_y, "squares"
    else:
        per_row, rows = target.cols, target.rows
        along, across, unit = target.cols, target.rows, "disks"
    if per_row == rows or not res.image_points:
        return ""
    upright = 0
    for pts in res.image_points.values():
        v = np.asarray(pts, float)[per_row - 1] - np.asarray(pts, float)[0]
        upright += abs(v[1]) > abs(v[0])
    n = len(res.image_points)
    if upright < PORTRAIT_SHARE * n:
        return ""
    return (
        f"WARNING: in {upright} of {n} images the target's rows (--cols {along} {unit}) run "
        f"up-down, its columns (--rows {across}) left-right: swap --rows and --cols (--cols "
        "counts along a row of the board held in landscape). The calibration is unaffected "
        "(the same points, numbered along the other side); ignore this if the target was "
        "held in portrait"
    )


def baseline_check(
    res: StereoCalibrationResult,
    left_table: dict,
    right_table: dict,
    square_mm: float,
    rig_name: str,
    force: bool,
) -> str:
    """Compare the calibrated baseline with rig.toml's (the cameras' ``position_mm``).

    A chessboard whose squares are not ``--square-mm`` scales every translation by the
    ratio (preset: 24-mm squares given for the 26-mm board, 46.1 mm for 50 mm), and the
    intrinsics do not show it. Refused beyond :data:`MAX_BASELINE_CHANGE` unless ``force``.

    Returns
    -------
    str
        A note for the report (empty when rig.toml has no baseline).

    Raises
    ------
    CalibrationError
        ``baseline_mismatch``, naming ``--square-mm`` and the square size that would give
        the rig's baseline.
    """
    lp, rp = left_table.get("position_mm"), right_table.get("position_mm")
    if lp is None or rp is None:
        return ""
    old = float(np.linalg.norm(np.subtract(rp, lp)))
    if old < 1.0:  # positions not set (a hand-built rig)
        return ""
    new = 1000.0 * res.baseline_m
    change = new / old - 1.0
    if abs(change) <= MAX_BASELINE_CHANGE:
        return f"baseline {new:.2f} mm, {rig_name} had {old:.2f} mm ({100 * change:+.1f} %)"
    msg = (
        f"stereo baseline {new:.2f} mm, but {rig_name} says {old:.2f} mm ({100 * change:+.1f} %"
        f" > {100 * MAX_BASELINE_CHANGE:.0f} %): a baseline scales with the chessboard's square"
        f" size, so --square-mm {square_mm:g} is probably wrong ({square_mm * old / new:.2f}"
        " mm would give the rig's baseline: measure the board over several squares and give "
        "--square-mm). If the cameras were moved and rig.toml's baseline is the stale one, "
        "give --force"
    )
    if not force:
        raise CalibrationError("baseline_mismatch", msg + ". Nothing was written")
    return "WARNING (--force): " + msg


# ------------------------------------------------------------------------------ rig.toml
def _with_fov(table: dict, fields: dict) -> dict:
    out = {**table, **fields}
    if "hfov_deg" in table:
        out["hfov_deg"] = math.degrees(2 * math.atan(fields["width"] / 2 / fields["fx"]))
    if "vfov_deg" in table:
        out["vfov_deg"] = math.degrees(2 * math.atan(fields["height"] / 2 / fields["fy"]))
    return out


# ------------------------------------------------------------------------------ runs
@dataclass
class CalibrationRun:
    """What a calibration command did.

    Attributes
    ----------
    rig : dict
        The updated ``rig.toml`` content.
    cameras : dict
        Camera name -> the keys written into ``[cameras.NAME]``.
    errors : dict
        Camera name -> {"mean_px": ..., "per_image_px": {image: px}}.
    rejected : list of str
        Images (or pairs) where the target was not found.
    result : IntrinsicsResult or StereoCalibrationResult
        The calibration itself.
    written : bool
        rig.toml was rewritten.
    backup : Path or None
        Copy of the previous rig.toml.
    """

    rig: dict
    cameras: dict[str, dict]
    errors: dict[str, dict]
    rejected: list[str]
    result: IntrinsicsResult | StereoCalibrationResult
    written: bool = False
    backup: Path | None = None
    notes: list[str] = field(default_factory=list)
    std_px: dict[str, dict[str, float]] = field(default_factory=dict)


def intrinsics_files(
    images: Sequence[str | Path],
    camera: str,
    rig_path: str | Path,
    target: Literal["chessboard", "disks"] = "chessboard",
    rows: int | None = None,
    cols: int | None = None,
    square_mm: float | None = None,
    polarity: Literal["auto", "dark", "bright"] = "auto",
    write: bool = True,
) -> CalibrationRun:
    """Calibrate one camera from image files and update ``rig.toml``.

    Parameters
    ----------
    images
        Files, folders or globs (see :func:`resolve_images`).
    camera
        Sensor name in ``rig.toml``.
    rig_path
        The rig file.
    target, rows, cols, square_mm
        See :func:`make_target`.
    polarity
        Disk target: ``dark`` disks (visible / NIR), ``bright`` (thermal); ``auto`` =
        bright for a thermal camera.
    write
        Rewrite ``rig.toml`` (else dry run).

    Raises
    ------
    CalibrationError
        ``no_images``, ``missing_rig``, ``unknown_camera``, ``unreadable``,
        ``blank_image``, ``size_mismatch``, ``too_few_images``, ``wrong_target`` (another
        board size or disk polarity is what the images show: named), ``focal_unconstrained``
        (the views cannot give the focal length: the fix named).
    """
    rig_path = Path(rig_path)
    run = intrinsics_rig(
        load_rig_toml(rig_path), rig_path, images, camera, target, rows, cols, square_mm, polarity
    )
    if write:
        run.backup = write_rig_toml(rig_path, run.rig)
        run.written = True
    return run


def intrinsics_rig(
    rig: dict,
    rig_path: str | Path,
    images: Sequence[str | Path],
    camera: str,
    target: Literal["chessboard", "disks"] = "chessboard",
    rows: int | None = None,
    cols: int | None = None,
    square_mm: float | None = None,
    polarity: Literal["auto", "dark", "bright"] = "auto",
) -> CalibrationRun:
    """:func:`intrinsics_files` on a rig already in memory; nothing is written.

    Parameters
    ----------
    rig
        The ``rig.toml`` content (not modified: the run's ``rig`` is a new dict).
    rig_path
        The rig file's path, for the messages.
    images, camera, target, rows, cols, square_mm, polarity
        As :func:`intrinsics_files`.

    Returns
    -------
    CalibrationRun
        ``written`` False.
    """
    rig_path = Path(rig_path)
    table = camera_table(rig, camera, rig_path)
    files = resolve_images(images, camera)
    arrays = [read_target_image(f) for f in files]
    names = [f.name for f in files]
    tgt = make_target(target, rows, cols, square_mm)
    pol = polarity
    if pol == "auto":
        pol = "bright" if table.get("kind") == "thermal" else "dark"
    res = calibrate_intrinsics(arrays, names, tgt, polarity=pol, camera=camera)
    w, h = int(table.get("width", res.image_size[0])), int(table.get("height", res.image_size[1]))
    if (w, h) != tuple(res.image_size):
        raise CalibrationError(
            "size_mismatch",
            f"images are {res.image_size[0]}x{res.image_size[1]} px, {camera} in "
            f"{rig_path.name} is {w}x{h} px",
        )
    fields = res.camera_fields()
    new = {**rig, "cameras": {**rig["cameras"], camera: _with_fov(table, fields)}}
    run = CalibrationRun(
        rig=new,
        cameras={camera: fields},
        errors={camera: {"mean_px": res.mean_error_px, "per_image_px": res.per_image_error_px}},
        rejected=list(res.rejected),
        result=res,
        notes=[
            f"dropped by the second pass (reprojection error > 2.5 x the median image's): "
            f"{', '.join(f'{n} ({e:.3f} px)' for n, e in res.dropped.items())}"
        ]
        if res.dropped
        else [],
        std_px={camera: res.std_px},
    )
    note = orientation_note(res, tgt)
    if note:
        run.notes.append(note)
    return run


def stereo_files(
    left: Sequence[str | Path],
    right: Sequence[str | Path],
    rig_path: str | Path,
    rows: int | None = None,
    cols: int | None = None,
    square_mm: float | None = None,
    left_camera: str | None = None,
    right_camera: str | None = None,
    write: bool = True,
    force: bool = False,
) -> CalibrationRun:
    """Calibrate the stereo pair from chessboard image files and update ``rig.toml``.

    Parameters
    ----------
    left, right
        Files, folders or globs of the left and right images (may be the same folder).
    rig_path
        The rig file; the pair is its ``[stereo]`` table unless the cameras are named.
    rows, cols, square_mm
        The chessboard (squares; default 10 x 7, 26 mm).
    left_camera, right_camera
        Sensor names (default: ``stereo.left`` / ``stereo.right`` of the rig, else
        ``rgb_left`` / ``rgb_right``).
    write
        Rewrite ``rig.toml`` (else dry run).
    force
        Write even when the baseline differs from rig.toml's by more than 2 %
        (:func:`baseline_check`).

    Raises
    ------
    CalibrationError
        As :func:`intrinsics_files`, plus ``missing_image`` (a view with one image only)
        and ``baseline_mismatch``.
    """
    rig_path = Path(rig_path)
    run = stereo_rig(
        load_rig_toml(rig_path),
        rig_path,
        left,
        right,
        rows,
        cols,
        square_mm,
        left_camera,
        right_camera,
        force,
    )
    if write:
        run.backup = write_rig_toml(rig_path, run.rig)
        run.written = True
    return run


def stereo_rig(
    rig: dict,
    rig_path: str | Path,
    left: Sequence[str | Path],
    right: Sequence[str | Path],
    rows: int | None = None,
    cols: int | None = None,
    square_mm: float | None = None,
    left_camera: str | None = None,
    right_camera: str | None = None,
    force: bool = False,
) -> CalibrationRun:
    """:func:`stereo_files` on a rig already in memory; nothing is written.

    Parameters
    ----------
    rig
        The ``rig.toml`` content (not modified: the run's ``rig`` is a new dict).
    rig_path
        The rig file's path, for the messages.
    left, right, rows, cols, square_mm, left_camera, right_camera, force
        As :func:`stereo_files`.

    Returns
    -------
    CalibrationRun
        ``written`` False.
    """
    rig_path = Path(rig_path)
    st = rig.get("stereo", {}) or {}
    ln = left_camera or st.get("left", "rgb_left")
    rn = right_camera or st.get("right", "rgb_right")
    lt, rt = camera_table(rig, ln, rig_path), camera_table(rig, rn, rig_path)
    pairs = pair_images(resolve_images(left, ln), resolve_images(right, rn), ln, rn)
    L = [read_target_image(p[1]) for p in pairs]
    R = [read_target_image(p[2]) for p in pairs]
    for (key, lp, rp), a, b in zip(pairs, L, R, strict=True):
        if a.shape[:2] != b.shape[:2]:
            raise CalibrationError(
                "size_mismatch",
                f"view {key}: {lp.name} is {a.shape[1]}x{a.shape[0]} px, {rp.name} "
                f"{b.shape[1]}x{b.shape[0]} px",
            )
    board = make_target("chessboard", rows, cols, square_mm)
    assert isinstance(board, ChessboardTarget)
    names = [p[0] for p in pairs]
    res = calibrate_stereo(L, R, names, board)
    base_note = baseline_check(res, lt, rt, board.square_mm, rig_path.name, force)
    fields = res.rig_fields(
        left_position_mm=lt.get("position_mm", [0.0, 0.0, 0.0]),
        left_rotation_deg=lt.get("rotation_deg", [0.0, 0.0, 0.0]),
    )
    new_l = _with_fov(lt, fields["left"])
    new_r = _with_fov(rt, fields["right"])
    new = {**rig, "cameras": {**rig["cameras"], ln: new_l, rn: new_r}}
    new.setdefault("stereo", {"left": ln, "right": rn})
    run = CalibrationRun(
        rig=new,
        cameras={ln: fields["left"], rn: fields["right"]},
        errors={
            ln: {
                "mean_px": res.mean_error_px["left"],
                "per_image_px": {k: v["left"] for k, v in res.per_image_error_px.items()},
            },
            rn: {
                "mean_px": res.mean_error_px["right"],
                "per_image_px": {k: v["right"] for k, v in res.per_image_error_px.items()},
            },
        },
        rejected=list(res.rejected),
        result=res,
        notes=[f"baseline {1000 * res.baseline_m:.2f} mm, joint RMS {res.rms_px:.3f} px"],
    )
    for note in (base_note, orientation_note(res.left, board)):
        if note:
            run.notes.append(note)
    return run


# ------------------------------------------------------------------------------ typer
def _report(run: CalibrationRun, rig_path: Path) -> None:
    for name, e in run.errors.items():
        typer.echo(f"{name}: mean reprojection error {e['mean_px']:.3f} px")
        for img, v in e["per_image_px"].items():
            typer.echo(f"  {img}: {v:.3f} px")
    for note in run.notes:
        typer.echo(note)
    if run.rejected:
        typer.echo(f"rejected (target not found): {', '.join(run.rejected)}")
    else:
        typer.echo("rejected: none")
    for name, f in run.cameras.items():
        typer.echo(
            f"{name}: fx {f['fx']:.2f} fy {f['fy']:.2f} cx {f['cx']:.2f} cy {f['cy']:.2f} px, "
            f"distortion {', '.join(f'{v:.5f}' for v in f['distortion'])}"
        )
        sd = run.std_px.get(name)
        if sd:
            typer.echo(
                f"{name}: standard deviation fx {sd['fx']:.2f} ({100 * sd['fx'] / f['fx']:.2f} %)"
                f" fy {sd['fy']:.2f} cx {sd['cx']:.2f} cy {sd['cy']:.2f} px"
            )
        if "position_mm" in f:
            typer.echo(
                f"{name}: position {', '.join(f'{v:.2f}' for v in f['position_mm'])} mm, "
                f"rotation {', '.join(f'{v:.3f}' for v in f['rotation_deg'])} deg"
            )
    if run.written:
        typer.echo(f"wrote {rig_path} (previous file: {run.backup})")
    else:
        typer.echo(f"dry run: {rig_path} not changed")


def _fail(exc: CalibrationError) -> None:
    typer.echo(f"error: {exc}", err=True)
    raise typer.Exit(2)


#: Target options shared by the calibrate commands that read chessboards or disk plates.
TargetOpt = Annotated[str, typer.Option(help="chessboard or disks")]
RowsOpt = Annotated[
    int | None, typer.Option(help="Squares per column (chessboard, 7) / disk rows (3)")
]
ColsOpt = Annotated[
    int | None, typer.Option(help="Squares per row (chessboard, 10) / disk columns (4)")
]
SquareOpt = Annotated[
    float | None, typer.Option(help="Square side (26) / disk diameter and gap (40), mm")
]


def intrinsics(
    images: Annotated[
        list[Path], typer.Argument(help="Image files, folders or glob patterns", show_default=False)
    ],
    camera: Annotated[str, typer.Option("--camera", help="Sensor name in rig.toml")],
    rig: Annotated[Path, typer.Option("--rig", help="rig.toml to update")],
    target: TargetOpt = "chessboard",
    rows: RowsOpt = None,
    cols: ColsOpt = None,
    square_mm: SquareOpt = None,
    polarity: Annotated[
        str, typer.Option(help="Disks: dark, bright or auto (bright for thermal)")
    ] = "auto",
    write: Annotated[bool, typer.Option("--write/--dry-run", help="Rewrite rig.toml")] = True,
) -> None:
    """Calibrate one camera's intrinsics and distortion from target images.

    15-20 views of the chessboard (a thermal camera: the heated-disk plate, --target disks)
    tilted by 20-40° about both axes, at the centre, corners and edges of the image. Views
    that do not constrain the focal length (all facing the camera) are refused, as is a
    board whose --rows / --cols do not match the one seen (the sizes found are named).
    Protocol and output: docs/calibration.md.
    """
    try:
        run = intrinsics_files(
            images,
            camera,
            rig,
            target,
            rows,
            cols,
            square_mm,
            polarity,
            write,  # type: ignore[arg-type]
        )
    except CalibrationError as exc:
        _fail(exc)
        return
    _report(run, rig)


def stereo(
    left: Annotated[str, typer.Option("--left", help="Folder or glob of the left images")],
    right: Annotated[str, typer.Option("--right", help="Folder or glob of the right images")],
    rig: Annotated[Path, typer.Option("--rig", help="rig.toml to update")],
    rows: Annotated[int | None, typer.Option(help="Chessboard squares per column (7)")] = None,
    cols: Annotated[int | None, typer.Option(help="Chessboard squares per row (10)")] = None,
    square_mm: Annotated[float | None, typer.Option(help="Square side, mm (26)")] = None,
    left_camera: Annotated[
        str | None, typer.Option(help="Left sensor name [default: stereo.left]")
    ] = None,
    right_camera: Annotated[
        str | None, typer.Option(help="Right sensor name [default: stereo.right]")
    ] = None,
    write: Annotated[bool, typer.Option("--write/--dry-run", help="Rewrite rig.toml")] = True,
    force: Annotated[
        bool,
        typer.Option(help="Write even if the baseline differs from rig.toml's by more than 2 %"),
    ] = False,
) -> None:
    """Calibrate the stereo pair (both intrinsics and the left -> right pose).

    Simultaneous chessboard pairs (both cameras' images of each view, named
    <view>_<camera>), tilted by 20-40° about both axes. A baseline more than 2 % from
    rig.toml's is refused (a wrong --square-mm scales it), unless --force. Protocol and
    output: docs/calibration.md.
    """
    try:
        run = stereo_files(
            [left], [right], rig, rows, cols, square_mm, left_camera, right_camera, write, force
        )
    except CalibrationError as exc:
        _fail(exc)
        return
    _report(run, rig)


#: ``phenofuse calibrate`` commands of this module (the CLI mounts them).
app = typer.Typer(help="Camera and stereo calibration.", no_args_is_help=True)
app.command("intrinsics")(intrinsics)
app.command("stereo")(stereo)
