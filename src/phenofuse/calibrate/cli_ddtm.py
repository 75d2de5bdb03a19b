"""``phenofuse calibrate ddtm``: the distance-dependent homography from heated-disk images.

Reads an index CSV (columns ``camera, distance_m, path``; an optional ``set`` column keeps
the ``disks`` rows, as the simulator's ``calibration/index.csv`` lists them; paths relative
to the CSV's folder or its parent), finds the disk centroids in every image (dark disks in
the visible / NIR cameras, warm disks in the thermal camera), fits one DDTM per slave camera
(:func:`phenofuse.calibrate.ddtm.fit_ddtm`) and reports, per slave:

* the coefficient table (thesis Fig. 26): ``h00`` ... ``h21``, whether it varies with
  distance, intercept and slope of ``h = intercept + slope * x`` (``x = 1/d`` in 1/m by
  default), the slope's standard deviation, R², RMSE and p-value of the per-distance values;
* the error per distance: RMS and largest distance (master px) between the master centroids
  and the slave centroids mapped by the model, and the RMS in mm on the target
  (``px * d / fx_master``), then the overall RMS;
* every distance listed but not used, with the reason (image missing, disks not found in the
  slave or the master image and why, inconsistent with the other distances);
* when ``rig.toml`` has poses for both cameras, how far the fitted DDTM is from the
  geometric one over the target's image area.

A slave is refused (no model) when fewer than ``--min-distances`` distances are usable or
when the usable distances span less than half of the listed range (the model would
extrapolate over most of it); it is flagged (written, with a warning) when fewer than 3/4 of
its listed distances are used. A refusal exits 2 and writes nothing; ``--keep-going``
writes the accepted slaves and exits 1.

Written (``--write``, default): the models to ``--out`` (default ``ddtm.json`` beside
``rig.toml``; per slave also a ``quality`` table: RMS px / mm, distances used and dropped,
warnings), the per-distance errors to ``<out stem>_errors.csv`` beside it, and the ``ddtm``
key of ``rig.toml`` (old file kept as a dated backup, :func:`phenofuse.calibrate.rigfile.
write_rig_toml`). ``--no-write`` prints the JSON.

:func:`fit_index`, :func:`ddtm_payload`, :func:`write_ddtm_files` and :func:`ddtm_key` are
the command without its printing (``phenofuse calibrate all`` chains them on a rig in
memory).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated

import numpy as np
import pandas as pd
import tifffile
import typer

from phenofuse.calibrate.ddtm import (
    PARALLAX,
    DdtmFit,
    DdtmParams,
    fit_ddtm,
    geometric_ddtm,
    read_ddtm,
)
from phenofuse.calibrate.targets import DiskDetection, DiskTarget, find_disks
from phenofuse.config import RigConfig
from phenofuse.io.images import write_json, write_text

#: Share of a slave's listed distances below which its fit is flagged.
MIN_USED_SHARE = 0.75
#: Share of the listed 1/d span the used distances must cover (else refused).
MIN_SPAN_SHARE = 0.5


def _resolve(path: str, index: Path) -> Path:
    p = Path(path)
    if p.is_absolute():
        return p
    for base in (index.parent, index.parent.parent):
        if (base / p).is_file():
            return base / p
    return index.parent / p


@dataclass
class Shot:
    """One listed image: its file and what the disk finder made of it."""

    path: Path
    detection: DiskDetection | None = None
    reason: str = ""

    @property
    def points(self) -> np.ndarray | None:
        return None if self.detection is None else self.detection.points


def read_index(index: Path) -> pd.DataFrame:
    """The ``disks`` rows of an index CSV (``camera, distance_m, path[, set]``).

    Raises
    ------
    ValueError
        Missing columns, a non-numeric distance, or one camera listed twice at one distance
        (the message names the file and the rows).
    """
    try:
        df = pd.read_csv(index, dtype={"camera": str, "path": str})
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise ValueError(f"{index}: not a readable CSV ({exc})") from exc
    missing = {"camera", "distance_m", "path"} - set(df.columns)
    if missing:
        raise ValueError(
            f"{index}: missing column(s) {', '.join(sorted(missing))} (expected camera, "
            "distance_m, path and optionally set = disks)"
        )
    if "set" in df.columns:
        df = df[df["set"] == "disks"]
    d = pd.to_numeric(df["distance_m"], errors="coerce")
    if d.isna().any():
        bad = df.loc[d.isna(), "distance_m"].tolist()[:3]
        raise ValueError(f"{index}: distance_m must be metres, got {bad}")
    df = df.assign(distance_m=d.round(4))
    dup = df[df.duplicated(["camera", "distance_m"], keep=False)]
    if len(dup):
        first = dup.iloc[0]
        raise ValueError(
            f"{index}: camera {first.camera} is listed {int((dup.camera == first.camera).sum())}"
            f" times at {first.distance_m:g} m; give one image per camera and distance"
        )
    return df


def disk_shots(index: Path, rig: RigConfig, target: DiskTarget) -> dict[str, dict[float, Shot]]:
    """Every listed image with its disk detection: ``{camera: {distance_m: Shot}}``.

    Cameras not in ``rig`` are left out; a missing or unreadable file is a shot without
    detection and with the reason.
    """
    out: dict[str, dict[float, Shot]] = {}
    for row in read_index(index).itertuples():
        if row.camera not in rig.cameras:
            continue
        path = _resolve(row.path, index)
        shot = Shot(path)
        polarity = "bright" if rig.cameras[row.camera].kind == "thermal" else "dark"
        try:
            img = tifffile.imread(path)
        except FileNotFoundError:
            shot.reason = f"{path.name} not found"
        except (OSError, ValueError) as exc:
            shot.reason = f"{path.name} unreadable ({exc})"
        else:
            shot.detection = find_disks(img, target, polarity)
            if shot.detection.points is None:
                shot.reason = f"disks not found in {path.name}: {shot.detection.reason}"
        out.setdefault(row.camera, {})[float(row.distance_m)] = shot
    return out


def disk_centroids(index: Path, rig: RigConfig, target: DiskTarget) -> dict[str, dict]:
    """Centroids per camera and distance: ``{camera: {distance_m: N x 2 array or None}}``."""
    return {
        cam: {d: s.points for d, s in by_d.items()}
        for cam, by_d in disk_shots(index, rig, target).items()
    }


@dataclass
class SlaveResult:
    """The DDTM of one slave camera, its errors and the verdict."""

    camera: str
    listed: list[float]
    dropped: list[tuple[float, str]]
    fit: DdtmFit | None = None
    refused: str = ""
    warnings: list[str] = field(default_factory=list)
    rms_mm: np.ndarray | None = None
    geometry_px: float | None = None

    def quality(self) -> dict:
        """JSON-ready summary written beside the model."""
        assert self.fit is not None
        f = self.fit
        return {
            "distances_listed": len(self.listed),
            "distances_used": [float(d) for d in f.distances_m],
            "dropped": [{"distance_m": d, "reason": r} for d, r in self.dropped],
            "rms_px": round(f.rmse_px, 4),
            "rms_mm": round(float(np.sqrt(np.mean(self.rms_mm**2))), 4),
            "max_px": round(float(f.reprojection_max_px.max()), 4),
            "per_distance": [
                {
                    "distance_m": float(d),
                    "n": int(n),
                    "rms_px": round(float(e), 4),
                    "max_px": round(float(w), 4),
                    "rms_mm": round(float(m), 4),
                }
                for d, n, e, w, m in zip(
                    f.distances_m,
                    f.n_points,
                    f.reprojection_rmse_px,
                    f.reprojection_max_px,
                    self.rms_mm,
                    strict=True,
                )
            ],  # fmt: skip
            "geometry_max_px": None if self.geometry_px is None else round(self.geometry_px, 3),
            "warnings": list(self.warnings),
        }


def _has_pose(rig: RigConfig, name: str) -> bool:
    cam = rig.cameras[name]
    return any(abs(v) > 0 for v in (*cam.position_mm, *cam.rotation_deg))


def _geometry_gap(rig: RigConfig, slave: str, fit: DdtmFit, pairs: dict) -> float | None:
    """Largest distance (px) between the fitted and the rig.toml-geometry DDTM over the
    slave centroids used, or None when the rig has no pose for the pair."""
    if not (_has_pose(rig, slave) or _has_pose(rig, rig.master)):
        return None
    from phenofuse.geometry import rig_cameras

    cams = rig_cameras(rig)
    worst = 0.0
    for d in fit.distances_m:
        s = pairs[float(d)]
        p = np.column_stack([s, np.ones(len(s))])
        a = p @ fit.model.homography(float(d)).T
        b = p @ geometric_ddtm(cams[slave], cams[rig.master], float(d)).T
        e = np.linalg.norm(a[:, :2] / a[:, 2:] - b[:, :2] / b[:, 2:], axis=1)
        worst = max(worst, float(e.max()))
    return worst


def fit_slave(
    camera: str, shots: dict[str, dict[float, Shot]], rig: RigConfig, params: DdtmParams
) -> SlaveResult:
    """Fit one slave's DDTM from its shots and the master's, with the refusal rules."""
    master = rig.master
    mine = shots[camera]
    listed = sorted(mine)
    dists, sl, ma, dropped = [], [], [], []
    pairs = {}
    for d in listed:
        s, m = mine[d], shots[master].get(d)
        if m is None:
            dropped.append((d, f"no {master} (master) image at this distance in the index"))
        elif s.points is None:
            dropped.append((d, s.reason))
        elif m.points is None:
            dropped.append((d, f"master {master}: {m.reason}"))
        else:
            dists.append(d)
            sl.append(np.asarray(s.points, float))
            ma.append(np.asarray(m.points, float))
            pairs[d] = sl[-1]
    res = SlaveResult(camera, listed, dropped)
    try:
        fit = fit_ddtm(dists, sl, ma, params)
    except ValueError as exc:
        res.refused = f"{exc}. Distances left out before the fit: " + (
            "; ".join(f"{d:g} m: {r}" for d, r in dropped) or "none"
        )
        return res
    res.dropped = sorted(dropped + list(fit.skipped))
    res.fit = fit
    used = fit.distances_m
    inv = 1.0 / np.asarray(listed)
    span_listed = float(np.ptp(inv))
    if span_listed > 0 and float(np.ptp(1.0 / used)) < MIN_SPAN_SHARE * span_listed:
        res.refused = (
            f"disks usable at {used.min():g}-{used.max():g} m only, of {min(listed):g}-"
            f"{max(listed):g} m listed: the model would extrapolate over most of the range. "
            "Check the images named under 'dropped' (target in view? disks warm?)"
        )
    elif len(used) < MIN_USED_SHARE * len(listed):
        res.warnings.append(
            f"only {len(used)} of {len(listed)} listed distances used (see 'dropped')"
        )
    fx_m = float(rig.cameras[master].fx)
    res.rms_mm = fit.reprojection_rmse_px * used * 1000.0 / fx_m
    res.geometry_px = _geometry_gap(rig, camera, fit, pairs)
    return res


def _print_slave(r: SlaveResult, master: str, params: DdtmParams) -> None:
    echo = typer.echo
    if r.fit is None:
        echo(f"{r.camera} -> {master}: REFUSED, {r.refused}")
        return
    f = r.fit
    x = "1/d (1/m)" if f.model.regressor == "inverse_distance" else "d (m)"
    echo(
        f"{r.camera} -> {master}: {len(f.distances_m)} of {len(r.listed)} distances "
        f"({f.distances_m.min():.2f}-{f.distances_m.max():.2f} m), "
        f"{int(f.n_points.sum())} centroid pairs; h = intercept + slope * x, x = {x}"
    )
    echo(
        f"  {'coef':<5}{'varying':<9}{'intercept':>14}{'slope':>14}{'slope sd':>11}"
        f"{'R²':>8}{'RMSE':>11}{'p':>10}"
    )
    for c in f.model.coefficients.values():
        vary = "yes" if c.varying else "no"
        if c.varying and c.name in PARALLAX and not c.p_value <= params.alpha:
            vary = "yes*"
        sd = "" if not np.isfinite(c.slope_sd) else f"{c.slope_sd:.3g}"
        echo(
            f"  {c.name:<5}{vary:<9}{c.intercept:>14.7g}{c.slope:>14.7g}{sd:>11}"
            f"{c.r2:>8.3f}{c.rmse:>11.3g}{c.p_value:>10.2g}"
        )
    if any(
        c.varying and c.name in PARALLAX and not c.p_value <= params.alpha
        for c in f.model.coefficients.values()
    ):
        echo("  * parallax term, always fitted (its per-distance trend is not significant)")
    echo(f"  {'distance m':>10}{'n':>4}{'RMS px':>9}{'max px':>9}{'RMS mm':>9}")
    for d, n, e, w, mm in zip(
        f.distances_m, f.n_points, f.reprojection_rmse_px, f.reprojection_max_px, r.rms_mm,
        strict=True,
    ):  # fmt: skip
        echo(f"  {d:>10.2f}{n:>4d}{e:>9.3f}{w:>9.3f}{mm:>9.3f}")
    q = r.quality()
    echo(
        f"  overall: RMS {q['rms_px']:.3f} px ({q['rms_mm']:.3f} mm on the target), "
        f"largest {q['max_px']:.3f} px"
    )
    if r.geometry_px is not None:
        echo(f"  vs the rig.toml poses (geometric DDTM): within {r.geometry_px:.2f} px")
    for d, why in r.dropped:
        echo(f"  dropped {d:g} m: {why}")
    for w in r.warnings:
        echo(f"  WARNING: {w}")
    if r.refused:
        echo(f"  REFUSED: {r.refused}")


def _errors_csv(results: list[SlaveResult]) -> str:
    rows = []
    for r in results:
        if r.fit is None:
            continue
        f = r.fit
        for d, n, e, w, mm in zip(
            f.distances_m, f.n_points, f.reprojection_rmse_px, f.reprojection_max_px,
            r.rms_mm, strict=True,
        ):  # fmt: skip
            rows.append(
                {"slave": r.camera, "distance_m": float(d), "used": True, "n": int(n),
                 "rms_px": round(float(e), 4), "max_px": round(float(w), 4),
                 "rms_mm": round(float(mm), 4), "reason": ""}
            )  # fmt: skip
        for d, why in r.dropped:
            rows.append(
                {"slave": r.camera, "distance_m": d, "used": False, "n": 0, "rms_px": None,
                 "max_px": None, "rms_mm": None, "reason": why}
            )  # fmt: skip
    df = pd.DataFrame(rows).sort_values(["slave", "distance_m"])
    return df.to_csv(index=False)


def ddtm(
    index: Annotated[
        Path,
        typer.Option(
            "--index",
            help="CSV: camera, distance_m, path [, set]; rows with set = disks are used",
        ),
    ],
    rig: Annotated[Path, typer.Option("--rig", help="rig.toml to update")],
    out: Annotated[
        Path | None, typer.Option("--out", help="DDTM file [default: ddtm.json beside rig.toml]")
    ] = None,
    alpha: Annotated[
        float, typer.Option(help="Significance level of a coefficient's trend with distance")
    ] = 0.05,
    min_distances: Annotated[
        int, typer.Option(help="Fewest usable distances per slave (else refused)")
    ] = 5,
    keep_going: Annotated[
        bool,
        typer.Option(help="Write the accepted slaves when some are refused (exit 1)"),
    ] = False,
    write: Annotated[bool, typer.Option(help="Write the file and update rig.toml")] = True,
) -> None:
    """Fit the DDTM of every slave camera from heated-disk target images (thesis Eq. 10).

    The plate faces the rig at many distances (thesis: 1.0-2.2 m every 0.05 m, at least
    --min-distances), seen by the master and every slave at once. Prints per slave the
    coefficient table, the error per distance and overall (px, mm on the target) and the
    distances dropped with the reason; writes ddtm.json, ddtm_errors.csv and rig.toml's
    ddtm key. Index format, protocol and output: docs/calibration.md.
    """
    from phenofuse.calibrate.rigfile import load_rig_toml, write_rig_toml

    try:
        rig_cfg = RigConfig.load(rig)
        params = DdtmParams(alpha=alpha, min_distances=min_distances)
        results = fit_index(index, rig_cfg, params)
    except (OSError, ValueError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc
    master = rig_cfg.master
    for r in results:
        _print_slave(r, master, params)
    accepted = [r for r in results if r.fit is not None and not r.refused]
    refused = [r for r in results if r not in accepted]
    if not accepted:
        typer.echo("error: no DDTM could be fitted; nothing written", err=True)
        raise typer.Exit(2)
    if refused and not keep_going:
        typer.echo(
            f"error: refused {', '.join(r.camera for r in refused)}; nothing written "
            "(fix the images named above, or --keep-going to write the others)",
            err=True,
        )
        raise typer.Exit(2)
    target = out or rig.parent / "ddtm.json"
    payload = ddtm_payload(results, master, params)
    if write:
        errors = write_ddtm_files(target, payload, results)
        data = load_rig_toml(rig)
        data["ddtm"] = ddtm_key(target, rig)
        backup = write_rig_toml(rig, data)
        typer.echo(
            f"wrote {target} and {errors.name}; {rig} now points to it (backup "
            f"{backup.name if backup else 'none'})"
        )
    else:
        print(json.dumps(payload, indent=2))
        typer.echo(f"dry run: {target} and {rig} not changed")
    if refused:
        raise typer.Exit(1)


def fit_index(index: Path, rig: RigConfig, params: DdtmParams) -> list[SlaveResult]:
    """The DDTM of every slave listed in an index, with the refusal rules.

    Parameters
    ----------
    index
        CSV ``camera, distance_m, path[, set]`` (:func:`read_index`).
    rig
        The rig (intrinsics and poses: the mm errors and the geometric comparison).
    params
        Fit parameters.

    Returns
    -------
    list of SlaveResult
        One per slave camera listed, sorted by name; a refused one has ``refused`` set.

    Raises
    ------
    ValueError
        The index is unreadable or malformed, or lists no image of the master.
    """
    shots = disk_shots(index, rig, DiskTarget())
    master = rig.master
    if master not in shots:
        raise ValueError(
            f"{index}: no image of the master camera {master!r} (cameras listed: "
            f"{', '.join(sorted(shots)) or 'none of rig.toml'})"
        )
    return [fit_slave(cam, shots, rig, params) for cam in sorted(shots) if cam != master]


def ddtm_payload(results: list[SlaveResult], master: str, params: DdtmParams) -> dict:
    """The ``ddtm.json`` content of the accepted slaves (model and ``quality`` each)."""
    models = {
        r.camera: {**r.fit.model.to_dict(), "quality": r.quality()}
        for r in results
        if r.fit is not None and not r.refused
    }
    return {"master": master, "regressor": params.regressor, "slaves": models}


def write_ddtm_files(target: Path, payload: dict, results: list[SlaveResult]) -> Path:
    """Write ``ddtm.json`` (``target``) and ``<stem>_errors.csv`` beside it; returns the
    latter."""
    write_json(target, payload)
    errors = target.with_name(f"{target.stem}_errors.csv")
    write_text(errors, _errors_csv(results))
    return errors


def ddtm_key(target: Path, rig_path: Path) -> str:
    """rig.toml's ``ddtm`` value for the file ``target``: relative to the rig's folder when
    inside it."""
    return (
        str(target.relative_to(rig_path.parent))
        if target.is_relative_to(rig_path.parent)
        else str(target)
    )


def load_ddtm(rig: RigConfig) -> dict:
    """The DDTM models named by ``rig.ddtm`` (``{slave: DdtmModel}``), or ``{}``."""
    if not rig.ddtm or rig.source is None:
        return {}
    path = Path(rig.ddtm)
    return read_ddtm(path if path.is_absolute() else rig.source.parent / path)
