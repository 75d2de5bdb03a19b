"""``phenofuse calibrate white-balance``: the RGB cameras' ``channel_gains`` from a grey card.

Excess Red separates plants from soil at the thesis' threshold (0.05) on *relative
reflectance*, each channel's digital numbers divided by that channel's response
(:func:`phenofuse.segment.plant.rgb_plant_mask`). A flat grey or white card in daylight,
imaged by the RGB camera at any exposure that does not saturate it, gives that response:
the card's median DN per channel, scaled so that green is 1.

The command reads the card images (TIFF or any format OpenCV reads), takes the median of
each channel inside ``--roi`` (default: the central 20 % of the image), drops saturated and
black pixels, combines the images by their median and writes ``channel_gains`` into
``[cameras.NAME]`` of ``rig.toml`` (atomically, the old file kept as ``rig.toml.bak``);
``--dry-run`` prints without writing.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from phenofuse.calibrate.cli_stereo import resolve_images
from phenofuse.calibrate.intrinsics import CalibrationError
from phenofuse.calibrate.rigfile import (
    camera_table,
    load_rig_toml,
    read_target_image,
    write_rig_toml,
)

#: Least share of the region's pixels that must be usable (not saturated, not black).
MIN_USABLE = 0.5


def card_gains(
    rgb: np.ndarray,
    roi: tuple[int, int, int, int] | None = None,
    full_scale: float | None = None,
) -> tuple[float, float, float]:
    """R, G, B response of one grey-card image (G = 1).

    Parameters
    ----------
    rgb
        ``H x W x 3`` image (R, G, B), digital numbers.
    roi
        ``(x0, y0, x1, y1)`` pixels of the card (end exclusive); None = the central 20 %
        of the image in each direction.
    full_scale
        Saturation level (DN); pixels with a channel at or above it are left out. None =
        the dtype's maximum for integer images, no limit for float images.

    Returns
    -------
    tuple of float
        Median DN of R, G and B over the usable card pixels, divided by green's.

    Raises
    ------
    CalibrationError
        ``bad_shape`` (not RGB), ``bad_roi`` (empty or outside the image), ``card_unusable``
        (fewer than half of the region's pixels usable: saturated or black).
    """
    img = np.asarray(rgb)
    if img.ndim != 3 or img.shape[2] < 3:
        raise CalibrationError("bad_shape", f"expected an H x W x 3 RGB image, got {img.shape}")
    h, w = img.shape[:2]
    if roi is None:
        roi = (int(0.4 * w), int(0.4 * h), int(np.ceil(0.6 * w)), int(np.ceil(0.6 * h)))
    x0, y0, x1, y1 = (int(v) for v in roi)
    if not (0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h):
        raise CalibrationError("bad_roi", f"region {roi} is empty or outside the {w} x {h} image")
    if full_scale is None and np.issubdtype(img.dtype, np.integer):
        full_scale = float(np.iinfo(img.dtype).max)
    px = img[y0:y1, x0:x1, :3].reshape(-1, 3).astype(np.float64)
    usable = np.all(px > 0, axis=1)
    if full_scale is not None:
        usable &= np.all(px < full_scale, axis=1)
    if usable.mean() < MIN_USABLE:
        raise CalibrationError(
            "card_unusable",
            f"only {100 * usable.mean():.0f} % of the region's pixels are neither saturated "
            "nor black: shorten the exposure or move the region onto the card",
        )
    med = np.median(px[usable], axis=0)
    return tuple(float(v / med[1]) for v in med)  # type: ignore[return-value]


def white_balance_files(
    images: Sequence[str | Path],
    camera: str,
    rig_path: str | Path,
    roi: tuple[int, int, int, int] | None = None,
    write: bool = True,
) -> tuple[tuple[float, float, float], dict[str, tuple[float, float, float]]]:
    """``channel_gains`` of one RGB camera from grey-card image files; updates ``rig.toml``.

    Returns
    -------
    gains : tuple of float
        Median over the images of each channel's response (G = 1), rounded to 4 decimals.
    per_image : dict
        File name -> that image's gains.

    Raises
    ------
    CalibrationError
        ``missing_rig``, ``unknown_camera``, ``not_rgb``, ``no_images``, ``unreadable`` and
        those of :func:`card_gains` (naming the file).
    """
    rig_path = Path(rig_path)
    rig = load_rig_toml(rig_path)
    table = camera_table(rig, camera, rig_path)
    if table.get("kind") != "rgb":
        raise CalibrationError(
            "not_rgb", f"camera {camera!r} in {rig_path} is {table.get('kind')!r}, not rgb"
        )
    bits = table.get("bit_depth")
    full = float(2**bits - 1) if bits else None
    per_image: dict[str, tuple[float, float, float]] = {}
    for f in resolve_images(images, camera):
        try:
            per_image[f.name] = card_gains(read_target_image(f), roi, full)
        except CalibrationError as exc:
            raise CalibrationError(exc.reason, f"{f}: {exc}") from exc
    gains = tuple(round(float(v), 4) for v in np.median(list(per_image.values()), axis=0))
    if write:
        table["channel_gains"] = list(gains)
        write_rig_toml(rig_path, rig)
    return gains, per_image  # type: ignore[return-value]


def white_balance(
    images: Annotated[
        list[Path], typer.Argument(help="Grey-card images, folders or globs", show_default=False)
    ],
    camera: Annotated[str, typer.Option("--camera", help="RGB sensor name in rig.toml")],
    rig: Annotated[Path, typer.Option("--rig", help="rig.toml to update")],
    roi: Annotated[
        str | None,
        typer.Option(help="Card region x0,y0,x1,y1 in pixels [default: central 20 %]"),
    ] = None,
    write: Annotated[bool, typer.Option("--write/--dry-run", help="Rewrite rig.toml")] = True,
) -> None:
    """An RGB camera's channel_gains (relative reflectance for Excess Red) from a grey card."""
    try:
        box = tuple(int(v) for v in roi.split(",")) if roi else None
        if box is not None and len(box) != 4:
            raise CalibrationError("bad_roi", f"--roi {roi}: give x0,y0,x1,y1")
        gains, per_image = white_balance_files(images, camera, rig, box, write)  # type: ignore[arg-type]
    except (CalibrationError, ValueError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc
    for name, g in per_image.items():
        typer.echo(f"{name}: R {g[0]:.4f}  G {g[1]:.4f}  B {g[2]:.4f}")
    where = f"written to {rig}" if write else "dry run, rig.toml unchanged"
    typer.echo(f"{camera}: channel_gains = {list(gains)} ({len(per_image)} images; {where})")
