"""``phenofuse calibrate ddtm``: the distance-dependent homography from heated-disk images.

Reads an index CSV (``camera, distance_m, path``; an optional ``set`` column is filtered on
``disks``), finds the disk centroids in every image (dark disks in the visible / NIR
cameras, warm disks in the thermal camera), fits one DDTM per slave camera
(:func:`phenofuse.calibrate.ddtm.fit_ddtm`), writes the models to a JSON file and points
``rig.toml``'s ``ddtm`` key at it.
"""

from __future__ import annotations

import json
import shutil
import tomllib
from pathlib import Path
from typing import Annotated

import numpy as np
import pandas as pd
import tifffile
import tomli_w
import typer
from rich.console import Console
from rich.table import Table

from phenofuse.calibrate.ddtm import DdtmParams, fit_ddtm, read_ddtm
from phenofuse.calibrate.targets import DiskTarget, find_disk_centroids
from phenofuse.config import RigConfig
from phenofuse.io.images import write_json, write_text

console = Console(stderr=True)


def _resolve(path: str, index: Path) -> Path:
    p = Path(path)
    if p.is_absolute():
        return p
    for base in (index.parent, index.parent.parent):
        if (base / p).is_file():
            return base / p
    return index.parent / p


def disk_centroids(index: Path, rig: RigConfig, target: DiskTarget) -> dict[str, dict]:
    """Centroids per camera and distance: ``{camera: {distance_m: N x 2 array or None}}``."""
    df = pd.read_csv(index, dtype={"camera": str, "path": str})
    missing = {"camera", "distance_m", "path"} - set(df.columns)
    if missing:
        raise ValueError(f"{index}: missing column(s) {', '.join(sorted(missing))}")
    if "set" in df.columns:
        df = df[df["set"] == "disks"]
    out: dict[str, dict] = {}
    for row in df.itertuples():
        if row.camera not in rig.cameras:
            continue
        img = tifffile.imread(_resolve(row.path, index))
        polarity = "bright" if rig.cameras[row.camera].kind == "thermal" else "dark"
        pts = find_disk_centroids(img, target, polarity)
        out.setdefault(row.camera, {})[float(row.distance_m)] = pts
    return out


def ddtm(
    index: Annotated[Path, typer.Option("--index", help="CSV: camera, distance_m, path")],
    rig: Annotated[Path, typer.Option("--rig", help="rig.toml to update")],
    out: Annotated[
        Path | None, typer.Option("--out", help="DDTM file [default: ddtm.json beside rig.toml]")
    ] = None,
    alpha: Annotated[
        float, typer.Option(help="Significance level of a coefficient's trend with distance")
    ] = 0.05,
    write: Annotated[bool, typer.Option(help="Write the file and update rig.toml")] = True,
) -> None:
    """Fit the DDTM of every slave camera from heated-disk target images (thesis Eq. 10)."""
    rig_cfg = RigConfig.load(rig)
    master = rig_cfg.master
    try:
        points = disk_centroids(index, rig_cfg, DiskTarget())
    except (OSError, ValueError) as exc:
        console.print(f"[red]error[/]: {exc}")
        raise typer.Exit(2) from exc
    if master not in points:
        console.print(f"[red]error[/]: {index}: no image of the master camera {master!r}")
        raise typer.Exit(2)
    models: dict[str, dict] = {}
    params = DdtmParams(alpha=alpha)
    for cam, by_d in sorted(points.items()):
        if cam == master:
            continue
        dists, sl, ma, skipped = [], [], [], []
        for d, pts in sorted(by_d.items()):
            mpts = points[master].get(d)
            if pts is None or mpts is None:
                skipped.append(d)
                continue
            dists.append(d)
            sl.append(np.asarray(pts, float))
            ma.append(np.asarray(mpts, float))
        try:
            fit = fit_ddtm(dists, sl, ma, params)
        except ValueError as exc:
            console.print(f"[yellow]{cam}[/]: no DDTM ({exc})")
            continue
        models[cam] = fit.model.to_dict()
        table = Table(
            title=f"{cam} -> {master}: {len(dists)} distances"
            + (f", disks not found at {skipped}" if skipped else "")
        )
        for col in ("coef", "varying", "intercept", "slope", "R²", "RMSE", "p"):
            table.add_column(col)
        for c in fit.model.coefficients.values():
            table.add_row(
                c.name,
                "yes" if c.varying else "no",
                f"{c.intercept:.5g}",
                f"{c.slope:.5g}",
                f"{c.r2:.3f}",
                f"{c.rmse:.3g}",
                f"{c.p_value:.2g}",
            )
        console.print(table)
        console.print(
            f"  reprojection RMSE per distance: median "
            f"{float(np.nanmedian(fit.reprojection_rmse_px)):.2f} px"
        )
    if not models:
        console.print("[red]error[/]: no DDTM could be fitted")
        raise typer.Exit(2)
    target = out or rig.parent / "ddtm.json"
    if write:
        write_json(target, {"master": master, "regressor": params.regressor, "slaves": models})
        data = tomllib.loads(rig.read_text())
        data["ddtm"] = (
            str(target.relative_to(rig.parent))
            if target.is_relative_to(rig.parent)
            else str(target)
        )
        shutil.copy2(rig, rig.with_suffix(".toml.bak"))
        write_text(rig, tomli_w.dumps(data))
        console.print(f"wrote {target}; {rig} now points to it (backup {rig.name}.bak)")
    else:
        print(json.dumps({"master": master, "slaves": models}, indent=2))


def load_ddtm(rig: RigConfig) -> dict:
    """The DDTM models named by ``rig.ddtm`` (``{slave: DdtmModel}``), or ``{}``."""
    if not rig.ddtm or rig.source is None:
        return {}
    path = Path(rig.ddtm)
    return read_ddtm(path if path.is_absolute() else rig.source.parent / path)
