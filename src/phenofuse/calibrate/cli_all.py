"""``phenofuse calibrate all``: every calibration a calibration folder allows, in order, one
``rig.toml`` write and a calibration report (docs/calibration.md#calibrate-all).

The folder's ``index.csv`` (``set, view, camera, distance_m, path``, as the simulator's
``--preset calibration`` writes it) says which images there are; each step runs when the
index lists its images, in the documented order, on the rig *in memory* as the steps
before left it (the poses use the intrinsics just calibrated):

1. intrinsics of each camera with chessboard views: rows ``chessboard_ms``, per camera
   (:func:`~phenofuse.calibrate.cli_stereo.intrinsics_rig`);
2. thermal intrinsics: rows ``disks_tilted``, per camera (the same, heated-disk target);
3. the stereo pair: rows ``chessboard_rgb``
   (:func:`~phenofuse.calibrate.cli_stereo.stereo_rig`);
4. every slave's pose relative to the master: rows ``disks``, the facing series
   (:func:`~phenofuse.calibrate.cli_poses.poses_rig`, heated-disk target);
5. the DDTM of every slave: rows ``disks`` (:func:`~phenofuse.calibrate.cli_ddtm.fit_index`);
6. the response curves: ``captures.csv`` rows of kind ``panel`` and ``panel.toml``
   (:func:`~phenofuse.calibrate.cli_response.fit_responses`);
7. the white balance of each RGB camera: rows ``grey_card``, per camera
   (:func:`~phenofuse.calibrate.white_balance.white_balance_rig`).

After step 4 the right camera of the stereo pair is placed from the left one's new pose and
the pair's calibrated left -> right pose (as ``calibrate stereo`` after ``calibrate poses``
does): the pair keeps its chessboard baseline; the right camera's own disk fit is reported
beside it as a check.

A step that is refused (its reason and the fix printed) stops the run: exit 2, nothing
written. ``--keep-going`` runs the remaining steps (a camera whose intrinsics were refused
is left out of the poses), writes what was calibrated and exits 1. Otherwise ``rig.toml``
is written once at the end (:func:`~phenofuse.calibrate.rigfile.write_rig_toml`: atomic,
the previous version kept as a dated backup), with ``ddtm.json`` / ``ddtm_errors.csv``
beside it, and the report (:mod:`phenofuse.calibrate.report`) beside the rig. ``--dry-run``
prints and writes nothing (the report only when ``--report`` names it).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import numpy as np
import pandas as pd
import typer

from phenofuse.calibrate.intrinsics import CalibrationError
from phenofuse.calibrate.rigfile import load_rig_toml, write_rig_toml

if TYPE_CHECKING:  # pragma: no cover
    from phenofuse.calibrate.cli_poses import PoseRun
    from phenofuse.calibrate.cli_stereo import CalibrationRun

__all__ = [
    "AllRun",
    "FIXES",
    "Step",
    "calibrate_all",
    "calibrate_all_files",
    "read_calibration_index",
]

#: What each kind of step needs, told with its refusal (docs/calibration.md, protocol).
FIXES: dict[str, str] = {
    "intrinsics": (
        "15-20 chessboard views per camera (index set chessboard_ms), the board tilted by "
        "20-40° about both axes, at the image's centre, corners and edges; --ms-square-mm the "
        "board's square side"
    ),
    "thermal": (
        "10 or more views of the heated-disk plate (index set disks_tilted) tilted by 20-40° "
        "about both axes, 0.6-1.0 m from the camera, over the image"
    ),
    "stereo": (
        "simultaneous chessboard pairs of both RGB cameras (index set chessboard_rgb, images "
        "named <view>_<camera>), tilted by 20-40°; --rgb-square-mm the board's square side"
    ),
    "poses": (
        "the heated-disk plate facing the rig (index set disks) at 4 or more distances "
        "(thesis: 1.0-2.2 m every 0.05 m), seen by the master and every slave in each view; "
        "calibrate the intrinsics first"
    ),
    "ddtm": (
        "the facing heated-disk series (index set disks) at 5 or more distances spread over "
        "the canopy's range (thesis: 1.0-2.2 m every 0.05 m), the master at every distance"
    ),
    "response": (
        "~50 panel images per multispectral camera at exposures from 0.05x to 2.5x the "
        "auto-exposure, listed in captures.csv (kind = panel, with their ILS spectra), and "
        "panel.toml (--captures, --panel)"
    ),
    "white_balance": (
        "3 or more images of a flat grey card in daylight, not saturated (index set grey_card)"
    ),
}

#: Index sets read by the steps.
SETS = ("chessboard_ms", "disks_tilted", "chessboard_rgb", "disks", "grey_card")


# ------------------------------------------------------------------------------ records
@dataclass
class Step:
    """One step of ``calibrate all``.

    Attributes
    ----------
    name : str
        ``intrinsics ms800``, ``thermal intrinsics thermal``, ``stereo``, ``poses``,
        ``ddtm``, ``response``, ``white-balance rgb_left``.
    kind : str
        ``intrinsics``, ``thermal``, ``stereo``, ``poses``, ``ddtm``, ``response``,
        ``white_balance`` (the key of :data:`FIXES`).
    inputs : str
        What it read (``18 images (index set chessboard_ms)``).
    status : str
        ``done``, ``partial`` (some cameras refused, the others done), ``refused``,
        ``skipped`` (nothing to read) or ``not run`` (after a refusal).
    reason : str
        Why it was refused or skipped.
    lines : list of str
        Its summary, as printed.
    warnings : list of str
        Listed images missing, and alike.
    result : object
        What the reused function returned (see :func:`calibrate_all`).
    cameras : list of str
        Cameras it calibrated.
    seconds : float
        Wall time (s).
    subjects : list of str
        The cameras a per-camera step (intrinsics, stereo, white balance) is about, whether
        it succeeds or not.
    """

    name: str
    kind: str
    inputs: str = ""
    status: str = "not run"
    reason: str = ""
    lines: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    result: Any = None
    cameras: list[str] = field(default_factory=list)
    seconds: float = 0.0
    subjects: list[str] = field(default_factory=list)

    @property
    def fix(self) -> str:
        """What the step needs (:data:`FIXES`)."""
        return FIXES[self.kind]

    @property
    def refused(self) -> bool:
        """Refused wholly or in part."""
        return self.status in ("refused", "partial")


@dataclass
class AllRun:
    """What ``calibrate all`` did.

    Attributes
    ----------
    calibration_dir, index, rig_path : Path
        The inputs.
    before : dict
        ``rig.toml`` as read.
    rig : dict
        The calibrated rig (what is, or would be, written).
    steps : list of Step
        In order.
    ddtm_payload : dict or None
        ``ddtm.json``'s content, when the DDTM step fitted a slave.
    written : bool
        ``rig.toml`` was rewritten.
    backup : Path or None
        The dated backup of the previous ``rig.toml``.
    written_files : list of Path
        Every file written (rig, DDTM files, report).
    report : Path or None
        The calibration report written.
    keep_going : bool
        The run went on after a refusal.
    """

    calibration_dir: Path
    index: Path
    rig_path: Path
    before: dict
    rig: dict
    steps: list[Step] = field(default_factory=list)
    ddtm_payload: dict | None = None
    written: bool = False
    backup: Path | None = None
    written_files: list[Path] = field(default_factory=list)
    report: Path | None = None
    keep_going: bool = False

    @property
    def refused(self) -> list[Step]:
        """Steps refused wholly or in part."""
        return [s for s in self.steps if s.refused]

    @property
    def done(self) -> list[Step]:
        """Steps that calibrated something."""
        return [s for s in self.steps if s.status in ("done", "partial")]

    @property
    def exit_code(self) -> int:
        """0 all done, 1 ``--keep-going`` with refusals (the rest written or writable), 2
        refused (nothing written) or nothing calibrated."""
        if not self.done:
            return 2
        if self.refused:
            return 1 if self.keep_going else 2
        return 0

    def step(self, kind: str) -> list[Step]:
        """The steps of one kind, in order."""
        return [s for s in self.steps if s.kind == kind]


# ------------------------------------------------------------------------------ inputs
def read_calibration_index(index: Path) -> pd.DataFrame:
    """``index.csv`` with a ``file`` column: each row's path resolved against the CSV's
    folder, then its parent (as ``calibrate ddtm`` does).

    Raises
    ------
    CalibrationError
        ``no_index`` (missing or unreadable), ``bad_index`` (columns ``set``, ``camera``,
        ``path`` missing).
    """
    from phenofuse.calibrate.cli_ddtm import _resolve

    if not index.is_file():
        raise CalibrationError(
            "no_index",
            f"{index} not found: a calibration folder holds index.csv (set, view, camera, "
            "distance_m, path; docs/calibration.md)",
        )
    try:
        df = pd.read_csv(index, dtype=str, keep_default_na=False)
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise CalibrationError("no_index", f"{index}: not a readable CSV ({exc})") from exc
    missing = {"set", "camera", "path"} - set(df.columns)
    if missing:
        raise CalibrationError(
            "bad_index",
            f"{index}: missing column(s) {', '.join(sorted(missing))} (expected set, view, "
            "camera, distance_m, path)",
        )
    return df.assign(file=[_resolve(p, index) for p in df["path"]])


def _files(df: pd.DataFrame, step: Step) -> list[Path]:
    """The rows' files that exist; the missing ones become a warning of the step."""
    files = list(df["file"])
    gone = [f for f in files if not f.is_file()]
    if gone:
        shown = ", ".join(f.name for f in gone[:5]) + (" ..." if len(gone) > 5 else "")
        step.warnings.append(f"{len(gone)} of {len(files)} listed images not found: {shown}")
    return [f for f in files if f.is_file()]


def _images(rows: pd.DataFrame, name: str) -> str:
    """``18 images (set chessboard_ms)``."""
    return f"{len(rows)} image{'s' if len(rows) != 1 else ''} (set {name})"


def _find_beside(given: Path | None, calibration_dir: Path, name: str) -> Path | None:
    """``given``, else ``name`` in the calibration folder or its parent, else None."""
    if given is not None:
        return given
    for base in (calibration_dir, calibration_dir.parent):
        if (base / name).is_file():
            return base / name
    return None


def _panel_rows(captures: Path) -> int:
    """Rows of kind ``panel`` of a captures.csv (every row without a ``kind`` column)."""
    df = pd.read_csv(captures, dtype=str, keep_default_na=False)
    if "kind" not in df.columns:
        return len(df)
    return int((df["kind"] == "panel").sum())


# ------------------------------------------------------------------------------ steps
def _pose_of(table: dict) -> tuple[list[float], list[float]]:
    """A camera table's ``position_mm`` and ``rotation_deg`` (zero when absent)."""
    return (
        list(table.get("position_mm", [0.0, 0.0, 0.0])),
        list(table.get("rotation_deg", [0.0, 0.0, 0.0])),
    )


def _fmt(v: Sequence[float], digits: int = 2) -> str:
    """Numbers joined by spaces (``-25.01 69.99 -0.39``)."""
    return " ".join(f"{float(x):.{digits}f}" for x in v)


def _intrinsics_lines(run: CalibrationRun, previous: dict) -> list[str]:
    """Summary of a :class:`~.cli_stereo.CalibrationRun` of one camera."""
    from phenofuse.calibrate.report import THRESHOLDS

    res = run.result
    (name,) = run.cameras
    f, sd = run.cameras[name], run.std_px.get(name, {})
    old = previous["cameras"][name]
    lines = [
        f"{len(res.used)} views, RMS {res.rms_px:.3f} px (pass <= "
        f"{THRESHOLDS['reprojection_rms_px'].limit:g}), mean {res.mean_error_px:.3f} px; "
        f"dropped: "
        + (", ".join(f"{n} ({e:.2f} px)" for n, e in res.dropped.items()) or "none")
        + f"; target not found: {', '.join(res.rejected) or 'none'}",
        f"fx {f['fx']:.2f} fy {f['fy']:.2f} cx {f['cx']:.2f} cy {f['cy']:.2f} px"
        + (
            f" (sd fx {100 * sd['fx'] / f['fx']:.2f} %, cx {sd['cx']:.2f} cy {sd['cy']:.2f} px)"
            if sd
            else ""
        )
        + f"; was fx {old.get('fx', float('nan')):.2f} fy {old.get('fy', float('nan')):.2f} cx "
        f"{old.get('cx', float('nan')):.2f} cy {old.get('cy', float('nan')):.2f}",
        f"distortion {', '.join(f'{v:.5f}' for v in f['distortion'])}"
        + (f"; {res.tangential_note}" if res.tangential_note else ""),
    ]
    return lines + [n for n in run.notes if not n.startswith("dropped by the second pass")]


def _run_intrinsics(
    rig: dict,
    rig_path: Path,
    rows: pd.DataFrame,
    camera: str,
    kind: str,
    square_mm: float | None,
    step: Step,
) -> dict:
    """Intrinsics (``kind`` ``intrinsics``: chessboard, ``thermal``: disks) of one camera;
    the new rig."""
    from phenofuse.calibrate.cli_stereo import intrinsics_rig

    files = _files(rows, step)
    target = "disks" if kind == "thermal" else "chessboard"
    run = intrinsics_rig(rig, rig_path, files, camera, target, square_mm=square_mm)
    step.result, step.cameras = run, [camera]
    step.lines = _intrinsics_lines(run, rig)
    return run.rig


def _run_stereo(
    rig: dict, rig_path: Path, rows: pd.DataFrame, square_mm: float, step: Step
) -> dict:
    """The stereo pair; the new rig."""
    from phenofuse.calibrate.cli_stereo import stereo_rig

    files = _files(rows, step)
    run = stereo_rig(rig, rig_path, files, files, square_mm=square_mm)
    res = run.result
    step.result, step.cameras = run, list(run.cameras)
    step.lines = [
        f"{len(res.used)} pairs, joint RMS {res.rms_px:.3f} px, baseline "
        f"{1000 * res.baseline_m:.2f} mm; pairs without the board in both views: "
        f"{', '.join(res.rejected) or 'none'}"
    ]
    for name, f in run.cameras.items():
        step.lines.append(
            f"{name}: RMS {run.errors[name]['mean_px']:.3f} px mean; fx {f['fx']:.2f} fy "
            f"{f['fy']:.2f} cx {f['cx']:.2f} cy {f['cy']:.2f} px"
        )
    step.lines += [n for n in run.notes if not n.startswith("baseline ") or "had" in n]
    return run.rig


def _stereo_right_from_left(rig: dict, stereo_step: Step, poses_run: PoseRun) -> tuple[dict, str]:
    """Place the right camera from the left one's new pose and the pair's (R, T); a note
    comparing it with the right camera's own disk fit."""
    from phenofuse.calibrate.poses import rotation_angle_deg
    from phenofuse.geometry import rotation_matrix

    srun = stereo_step.result
    ln, rn = list(srun.cameras)
    lt, rt = rig["cameras"][ln], rig["cameras"][rn]
    lpos, lrot = _pose_of(lt)
    fields = srun.result.rig_fields(left_position_mm=lpos, left_rotation_deg=lrot)["right"]
    new = {k: fields[k] for k in ("position_mm", "rotation_deg")}
    note = f"{rn}: placed from {ln}'s pose and the stereo pair's ({ln} -> {rn})"
    if rn in poses_run.fields:
        own = poses_run.fields[rn]
        moved = float(np.linalg.norm(np.subtract(own["position_mm"], new["position_mm"])))
        turned = rotation_angle_deg(
            rotation_matrix(own["rotation_deg"]) @ rotation_matrix(new["rotation_deg"]).T
        )
        note += f"; its own disk fit is {moved:.2f} mm and {turned:.3f} deg from it"
    placed = {k: v for k, v in rt.items() if k not in ("position_sd_mm", "rotation_sd_deg")}
    cams = {**rig["cameras"], rn: {**placed, **new}}  # the disk fit's sd is not this pose's
    return {**rig, "cameras": cams}, note


def _run_poses(
    rig: dict, rig_path: Path, rows: pd.DataFrame, slaves: list[str], step: Step
) -> dict:
    """The slaves' poses from the facing disk series; the new rig (refused slaves
    unchanged)."""
    from phenofuse.calibrate.cli_poses import poses_rig

    files = _files(rows, step)
    run = poses_rig(rig, rig_path, files, target="disks", cameras=slaves)
    step.result, step.cameras = run, list(run.results)
    for name, res in run.results.items():
        f = run.fields[name]
        n_all = len(res.views) + len(res.dropped) + len(res.missing)
        step.lines.append(
            f"{name}: {len(res.views)}/{n_all} views, RMS {res.rms_master_px:.3f} / "
            f"{res.rms_slave_px:.3f} px, {res.rms_slave_mm:.2f} mm on the target; position "
            f"{_fmt(f['position_mm'])} mm, rotation {_fmt(f['rotation_deg'], 3)} deg (sd "
            f"{float(np.max(res.sigma_position_mm)):.2f} mm, "
            f"{float(np.max(res.sigma_rotation_deg)):.3f} deg)"
            + (
                "; dropped " + ", ".join(f"{v} ({e:.2f} px)" for v, e in res.dropped.items())
                if res.dropped
                else ""
            )
        )
    for name, why in run.skipped.items():
        step.warnings.append(f"{name} not calibrated: {why}")
    if run.refused:
        step.reason = "; ".join(run.refused.values())
    return run.rig


def _run_ddtm(
    rig: dict, rig_path: Path, index: Path, min_distances: int, step: Step
) -> tuple[dict, dict | None]:
    """Every slave's DDTM; the new rig (its ``ddtm`` key) and ``ddtm.json``'s content (None
    when no slave was fitted)."""
    from phenofuse.calibrate.cli_ddtm import ddtm_key, ddtm_payload, fit_index
    from phenofuse.calibrate.ddtm import DdtmParams
    from phenofuse.config import RigConfig

    cfg = RigConfig.model_validate(rig)
    params = DdtmParams(min_distances=min_distances)
    results = fit_index(index, cfg, params)
    step.result = results
    accepted = [r for r in results if r.fit is not None and not r.refused]
    step.cameras = [r.camera for r in accepted]
    for r in results:
        if r.fit is None or r.refused:
            continue
        q = r.quality()
        step.lines.append(
            f"{r.camera} -> {cfg.master}: {len(r.fit.distances_m)} of {len(r.listed)} distances "
            f"({r.fit.distances_m.min():.2f}-{r.fit.distances_m.max():.2f} m), RMS "
            f"{q['rms_px']:.3f} px ({q['rms_mm']:.3f} mm on the target), largest "
            f"{q['max_px']:.3f} px"
            + (
                f"; within {r.geometry_px:.2f} px of the poses' geometric DDTM"
                if r.geometry_px is not None
                else ""
            )
        )
        step.warnings += [f"{r.camera}: {w}" for w in r.warnings]
        step.warnings += [f"{r.camera}: dropped {d:g} m: {why}" for d, why in r.dropped]
    refused = [r for r in results if r not in accepted]
    if refused:
        step.reason = "; ".join(f"{r.camera}: {r.refused}" for r in refused)
    if not accepted:
        return rig, None
    payload = ddtm_payload(results, cfg.master, params)
    return {**rig, "ddtm": ddtm_key(rig_path.parent / "ddtm.json", rig_path)}, payload


def _run_response(
    rig: dict, rig_path: Path, captures: Path, panel: Path, ils: str | None, step: Step
) -> dict:
    """The multispectral cameras' response curves; the new rig."""
    from phenofuse.calibrate.cli_response import fit_responses, response_fields
    from phenofuse.calibrate.response import ResponseFitParams, summarise_issues
    from phenofuse.config import PanelConfig, RigConfig

    cfg = RigConfig.model_validate(rig)
    params = ResponseFitParams()
    fits, failed, by_camera = fit_responses(
        str(captures), PanelConfig.load(panel), cfg, rig_path, ils, params
    )
    step.result = {"fits": fits, "failed": failed, "by_camera": by_camera}
    step.cameras = list(fits)
    for name, fit in fits.items():
        old = cfg.cameras[name].response_coefficients
        change = f"{fit.curve.coefficients[0] / old[0] - 1:+.2%}" if old else "new"
        step.lines.append(
            f"{name}: R² {fit.r2:.5f}, RMSE {fit.rmse_dn:.2f} DN, {fit.n_samples} samples, "
            f"{fit.n_dropped} dropped, c1 {fit.curve.coefficients[0]:.6g} ({change})"
        )
        max_dn = float(cfg.cameras[name].max_dn)
        step.warnings += [
            f"{name}: {line}"
            for line in summarise_issues(fit.issues, len(by_camera[name]), max_dn, params)
        ]
    if failed:
        step.reason = "; ".join(f"{n}: no fit: {why}" for n, why in failed.items())
    if not fits:
        return rig
    return response_fields(rig, fits, "linear")


def _run_white_balance(
    rig: dict, rig_path: Path, rows: pd.DataFrame, camera: str, step: Step
) -> dict:
    """One RGB camera's ``channel_gains``; the new rig."""
    from phenofuse.calibrate.white_balance import white_balance_rig

    files = _files(rows, step)
    gains, per_image = white_balance_rig(rig, rig_path, files, camera)
    step.result = {"gains": gains, "per_image": per_image, "files": files}
    step.cameras = [camera]
    old = rig["cameras"][camera].get("channel_gains")
    for name, (g, box, n_px) in per_image.items():
        step.lines.append(
            f"{name}: R {g[0]:.4f} G {g[1]:.4f} B {g[2]:.4f} (card found at "
            f"{','.join(map(str, box))}, {n_px} px)"
        )
    step.lines.append(
        f"channel_gains = {list(gains)} ({len(per_image)} image"
        + ("s)" if len(per_image) != 1 else ")")
        + (f"; was {list(old)}" if old else "")
    )
    cams = {**rig["cameras"], camera: {**rig["cameras"][camera], "channel_gains": list(gains)}}
    return {**rig, "cameras": cams}


# ------------------------------------------------------------------------------ the run
def calibrate_all(
    calibration_dir: str | Path,
    rig_path: str | Path,
    captures: str | Path | None = None,
    panel: str | Path | None = None,
    ils: str | None = None,
    ms_square_mm: float = 24.0,
    rgb_square_mm: float = 26.0,
    min_distances: int = 5,
    keep_going: bool = False,
    echo: Callable[[str], None] | None = None,
) -> AllRun:
    """Run every calibration the folder's ``index.csv`` allows on ``rig.toml`` in memory.

    Nothing is written (:func:`calibrate_all_files` writes).

    Parameters
    ----------
    calibration_dir
        Folder holding ``index.csv`` (the simulator's ``calibration/``).
    rig_path
        The rig file to start from.
    captures, panel
        ``captures.csv`` with ``kind = panel`` rows and ``panel.toml`` of the response step;
        default: found in ``calibration_dir`` or its parent (the campaign root).
    ils
        ``--ils`` of the response step (default: the captures' ``ils`` column).
    ms_square_mm, rgb_square_mm
        Square side (mm) of the multispectral and of the stereo chessboard (thesis: 24,
        26); the stereo baseline scales with the latter.
    min_distances
        Fewest usable distances of a DDTM.
    keep_going
        Run the remaining steps after a refusal.
    echo
        Called with each step's header and summary lines as the run goes (None: silent).

    Returns
    -------
    AllRun
        ``result`` of each step: :class:`~.cli_stereo.CalibrationRun` (intrinsics, stereo),
        :class:`~.cli_poses.PoseRun` (poses), list of :class:`~.cli_ddtm.SlaveResult`
        (ddtm), ``{"fits", "failed", "by_camera"}`` (response), ``{"gains", "per_image",
        "files"}`` (white balance).

    Raises
    ------
    CalibrationError
        ``missing_rig``, ``no_index``, ``bad_index``.
    """
    say = echo or (lambda _line: None)
    cal = Path(calibration_dir)
    rig_path = Path(rig_path)
    index = cal / "index.csv"
    before = load_rig_toml(rig_path)
    df = read_calibration_index(index)
    run = AllRun(cal, index, rig_path, before, before, keep_going=keep_going)
    cams = before.get("cameras", {})
    master = before.get("master", "ms800")
    by_set = {s: df[df["set"] == s] for s in SETS}

    def in_rig_order(rows: pd.DataFrame) -> list[str]:
        listed = list(dict.fromkeys(rows["camera"]))
        return [c for c in cams if c in listed] + [c for c in listed if c not in cams]

    # the plan: (step, callable(rig) -> rig)
    plan: list[tuple[Step, Callable[[dict], dict] | None]] = []
    for set_name, title, kind, square in (
        ("chessboard_ms", "intrinsics", "intrinsics", ms_square_mm),
        ("disks_tilted", "thermal intrinsics", "thermal", None),
    ):
        for cam in in_rig_order(by_set[set_name]):
            rows = by_set[set_name][by_set[set_name]["camera"] == cam]
            s = Step(f"{title} {cam}", kind, _images(rows, set_name), subjects=[cam])
            call = partial(_run_intrinsics, rig_path=rig_path, rows=rows, camera=cam,
                           kind=kind, square_mm=square, step=s)  # fmt: skip
            plan.append((s, call))
    pair = before.get("stereo", {}) or {}
    stereo = Step(
        "stereo",
        "stereo",
        _images(by_set["chessboard_rgb"], "chessboard_rgb"),
        subjects=[pair.get("left", "rgb_left"), pair.get("right", "rgb_right")],
    )
    if len(by_set["chessboard_rgb"]):
        plan.append(
            (
                stereo,
                lambda r: _run_stereo(r, rig_path, by_set["chessboard_rgb"], rgb_square_mm, stereo),
            )
        )
    else:
        plan.append((stereo, None))
        stereo.reason = "no chessboard_rgb rows in index.csv"
    poses = Step("poses", "poses", _images(by_set["disks"], "disks"))
    ddtm = Step("ddtm", "ddtm", poses.inputs)
    if len(by_set["disks"]):

        def do_poses(r: dict) -> dict:
            refused = {
                c
                for st in run.steps
                if st.kind in ("intrinsics", "thermal", "stereo") and st.refused
                for c in st.subjects
            }
            if master in refused:
                raise CalibrationError(
                    "master_not_calibrated",
                    f"the master {master}'s intrinsics were refused (above): its poses would "
                    "rest on stale intrinsics",
                )
            listed = in_rig_order(by_set["disks"])
            slaves = [c for c in listed if c != master and c not in refused]
            if master not in listed or not slaves:
                raise CalibrationError(
                    "no_slave_images",
                    f"the disks rows list {', '.join(listed)}: the poses need the master "
                    f"{master} and at least one slave (whose intrinsics were not refused)",
                )
            for c in sorted(refused & set(listed)):
                poses.warnings.append(f"{c} left out: its intrinsics were refused")
            fresh = {
                c
                for st in run.done
                if st.kind in ("intrinsics", "thermal", "stereo")
                for c in st.cameras
            }
            stale = [c for c in [master, *slaves] if c not in fresh]
            if stale:
                poses.warnings.append(
                    f"intrinsics of {', '.join(stale)} not calibrated by this run (no "
                    "chessboard_ms / disks_tilted / chessboard_rgb rows): their poses rest on "
                    f"{rig_path.name}'s fx fy cx cy"
                )
            r = _run_poses(r, rig_path, by_set["disks"], slaves, poses)
            if stereo.status == "done" and stereo.result is not None:
                ln = list(stereo.result.cameras)[0]
                if ln in poses.result.results or ln == master:
                    r, note = _stereo_right_from_left(r, stereo, poses.result)
                    poses.lines.append(note)
            return r

        def do_ddtm(r: dict) -> dict:
            r, run.ddtm_payload = _run_ddtm(r, rig_path, index, min_distances, ddtm)
            return r

        plan += [(poses, do_poses), (ddtm, do_ddtm)]
    else:
        poses.reason = ddtm.reason = "no disks rows in index.csv"
        plan += [(poses, None), (ddtm, None)]
    response = Step("response", "response")
    cap = _find_beside(Path(captures) if captures else None, cal, "captures.csv")
    pan = _find_beside(Path(panel) if panel else None, cal, "panel.toml")
    n_panel = _panel_rows(cap) if cap is not None and cap.is_file() else 0
    if cap is None or not n_panel:
        response.reason = (
            f"no panel rows in {cap}"
            if cap is not None
            else "no captures.csv beside the calibration folder (give --captures)"
        )
        plan.append((response, None))
    elif pan is None:
        response.reason = f"{cap} has panel rows but there is no panel.toml: give --panel"
        plan.append((response, None))
    else:
        response.inputs = f"{n_panel} panel captures ({cap.name}), {pan.name}"
        plan.append((response, lambda r: _run_response(r, rig_path, cap, pan, ils, response)))
    for cam in in_rig_order(by_set["grey_card"]):
        rows = by_set["grey_card"][by_set["grey_card"]["camera"] == cam]
        s = Step(
            f"white-balance {cam}",
            "white_balance",
            _images(rows, "grey_card"),
            subjects=[cam],
        )
        plan.append(
            (s, lambda r, rows=rows, cam=cam, s=s: _run_white_balance(r, rig_path, rows, cam, s))
        )

    rig = before
    n = len(plan)
    stop = False
    for k, (step, fn) in enumerate(plan, 1):
        run.steps.append(step)
        if fn is None:
            step.status = "skipped"
            say(f"[{k}/{n}] {step.name}: skipped ({step.reason})")
            continue
        if stop:
            say(f"[{k}/{n}] {step.name}: not run (a step above was refused)")
            continue
        t0 = time.perf_counter()
        say(f"[{k}/{n}] {step.name}: {step.inputs}")
        try:
            rig = fn(rig)
        except (CalibrationError, ValueError, OSError) as exc:
            step.status, step.reason = "refused", str(exc)
        else:
            step.status = ("partial" if step.cameras else "refused") if step.reason else "done"
        step.seconds = time.perf_counter() - t0
        for line in step.lines:
            say(f"  {line}")
        for w in step.warnings:
            say(f"  WARNING: {w}")
        if step.refused:
            say(f"  REFUSED ({step.name}): {step.reason}")
            say(f"  fix: {step.fix}")
            stop = not keep_going
    run.rig = rig
    return run


def calibrate_all_files(
    calibration_dir: str | Path,
    rig_path: str | Path,
    write: bool = True,
    report: str | Path | None = None,
    make_report: bool = True,
    echo: Callable[[str], None] | None = None,
    **options,
) -> AllRun:
    """:func:`calibrate_all`, then write ``rig.toml`` (once, atomically, with a dated
    backup), ``ddtm.json`` / ``ddtm_errors.csv`` beside it and the calibration report.

    Nothing is written when a step was refused without ``keep_going``, or with
    ``write=False`` (then only a report that ``report`` names explicitly).

    Parameters
    ----------
    calibration_dir, rig_path
        As :func:`calibrate_all`.
    write
        Write the rig and the DDTM files (else dry run).
    report
        The report's path (default ``calibration_report.html`` beside the rig).
    make_report
        Write the report.
    echo
        As :func:`calibrate_all`.
    **options
        The other arguments of :func:`calibrate_all`.

    Returns
    -------
    AllRun
    """
    from phenofuse.calibrate.cli_ddtm import write_ddtm_files

    run = calibrate_all(calibration_dir, rig_path, echo=echo, **options)
    blocked = run.exit_code == 2
    if write and not blocked:
        from phenofuse.config import RigConfig

        RigConfig.model_validate(run.rig)  # before anything is written
        if run.ddtm_payload is not None:
            ddtm_step = run.step("ddtm")[0]
            target = run.rig_path.parent / "ddtm.json"
            errors = write_ddtm_files(target, run.ddtm_payload, ddtm_step.result)
            run.written_files += [target, errors]
        run.backup = write_rig_toml(run.rig_path, run.rig)
        run.written = True
        run.written_files.insert(0, run.rig_path)
    if make_report and not blocked and (write or report is not None):
        from phenofuse.calibrate.report import write_report

        path = Path(report) if report else run.rig_path.parent / "calibration_report.html"
        run.report = write_report(run, path)
        run.written_files.append(run.report)
    return run


# ------------------------------------------------------------------------------ typer
def _summary(run: AllRun, echo: Callable[[str], None]) -> None:
    """The quality checks (the warns named) and the steps' statuses."""
    from phenofuse.calibrate.report import quality_checks

    checks = quality_checks(run)
    warn = [c for c in checks if c.verdict == "warn"]
    echo(
        f"quality: {len(checks) - len(warn)} pass, {len(warn)} warn (thresholds: "
        "docs/calibration.md#calibrate-all)"
    )
    for c in warn:
        echo(f"  warn: {c.describe()}")
    counts: dict[str, int] = {}
    for s in run.steps:
        counts[s.status] = counts.get(s.status, 0) + 1
    echo("steps: " + ", ".join(f"{v} {k}" for k, v in counts.items()))


def _seconds(x: float) -> str:
    """``12.3 s``."""
    return f"{x:.1f} s" if math.isfinite(x) else "-"


def calibrate_all_command(
    calibration_dir: Annotated[
        Path,
        typer.Argument(
            help="Calibration folder holding index.csv (set, view, camera, distance_m, path)",
            show_default=False,
        ),
    ],
    rig: Annotated[Path, typer.Option("--rig", help="rig.toml to update")],
    captures: Annotated[
        Path | None,
        typer.Option(
            help="captures.csv with kind = panel rows (response curves) (default: beside the "
            "calibration folder)"
        ),
    ] = None,
    panel: Annotated[
        Path | None, typer.Option(help="panel.toml (default: beside the calibration folder)")
    ] = None,
    ils: Annotated[
        str | None,
        typer.Option(help="ILS spectrum for every panel image (default: the captures' ils column)"),
    ] = None,
    ms_square_mm: Annotated[
        float, typer.Option(help="Square side of the multispectral chessboard, mm")
    ] = 24.0,
    rgb_square_mm: Annotated[
        float, typer.Option(help="Square side of the stereo chessboard, mm")
    ] = 26.0,
    min_distances: Annotated[
        int, typer.Option(help="Fewest usable distances of a DDTM (else refused)")
    ] = 5,
    report: Annotated[
        Path | None,
        typer.Option(
            "--report", help="Calibration report (default: calibration_report.html beside rig)"
        ),
    ] = None,
    no_report: Annotated[
        bool, typer.Option("--no-report", help="Do not write the calibration report")
    ] = False,
    keep_going: Annotated[
        bool,
        typer.Option(
            "--keep-going", help="Run the other steps after a refusal and write them (exit 1)"
        ),
    ] = False,
    write: Annotated[bool, typer.Option("--write/--dry-run", help="Rewrite rig.toml")] = True,
) -> None:
    """Calibrate the whole rig from a calibration folder, in order, and write a report.

    Runs every step index.csv allows: intrinsics (chessboard_ms), thermal intrinsics
    (disks_tilted), the stereo pair (chessboard_rgb), the slaves' poses and the DDTM
    (disks), the response curves (captures.csv panel rows and panel.toml beside the folder)
    and the white balance (grey_card), each on the rig as the steps before left it.
    rig.toml is written once at the end (previous version kept as a dated backup), with
    ddtm.json and the HTML report beside it. A refused step stops the run: exit 2, nothing
    written; --keep-going writes the rest and exits 1. docs/calibration.md#calibrate-all.
    """
    echo = typer.echo
    t0 = time.perf_counter()
    try:
        run = calibrate_all_files(
            calibration_dir,
            rig,
            write=write,
            report=report,
            make_report=not no_report,
            echo=echo,
            captures=captures,
            panel=panel,
            ils=ils,
            ms_square_mm=ms_square_mm,
            rgb_square_mm=rgb_square_mm,
            min_distances=min_distances,
            keep_going=keep_going,
        )
    except CalibrationError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    _summary(run, echo)
    code = run.exit_code
    if run.written:
        kept = (
            f" ({', '.join(s.name for s in run.refused)} refused, not applied)"
            if run.refused
            else ""
        )
        echo(
            f"wrote {', '.join(str(p) for p in run.written_files if p != run.report)}{kept} "
            f"(previous {rig.name}: {run.backup.name if run.backup else 'none'})"
        )
    elif code == 2:
        first = run.refused[0] if run.refused else None
        if first is not None:
            typer.echo(
                f"error: step '{first.name}' refused: {first.reason}\n  fix: {first.fix}\n"
                f"nothing written ({rig} unchanged): fix it, or --keep-going to write the "
                "other steps",
                err=True,
            )
        else:
            typer.echo(
                f"error: nothing to calibrate in {run.index}: no step found its images "
                f"(sets {', '.join(SETS)}; captures.csv / panel.toml)",
                err=True,
            )
    else:
        echo(f"dry run: {rig} not changed")
    if run.report is not None:
        echo(f"report: {run.report}")
    echo(f"done in {_seconds(time.perf_counter() - t0)}")
    if code:
        raise typer.Exit(code)
