"""``phenofuse calibrate white-balance``: the RGB cameras' ``channel_gains`` from a grey card.

Excess Red separates plants from soil at the thesis' threshold (0.05) on *relative
reflectance*, each channel's digital numbers divided by that channel's response
(:func:`phenofuse.segment.plant.rgb_plant_mask`). A flat grey or white card in daylight,
imaged by the RGB camera at any exposure that does not saturate it, gives that response:
the card's median DN per channel, scaled so that green is 1.

The command reads the card images (TIFF or any format OpenCV reads) and, in each, finds the
card (:func:`find_grey_card`: the largest region that is flat, uniform, compact, neither
saturated nor black) or reads ``--roi``; it takes the median of each channel over the card's
usable pixels, combines the images by their median and writes ``channel_gains`` into
``[cameras.NAME]`` of ``rig.toml`` (atomically, the old file kept as a dated backup);
``--dry-run`` prints without writing. An image where no card is found is refused, with
the fix (``--roi X0,Y0,X1,Y1``): averaging the whole image, or its centre, gives the soil's
colour (the issue: 0.957 / 0.674 for the card's 0.837 / 0.835).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import cv2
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
#: Largest relative spread (1.4826 MAD / median) of the grey values inside ``--roi``.
MAX_ROI_SPREAD = 0.05
#: What an image with a large saturated region is told.
OVEREXPOSED = "the card overexposed? shorten the exposure"
#: Card detection: a pixel is usable between these shares of full scale.
BLACK_SHARE, SATURATED_SHARE = 0.02, 0.98
#: Card detection: smallest card (px, and share of the image).
MIN_CARD_PX, MIN_CARD_SHARE = 400, 0.003
#: Card detection: least solidity (area / convex hull) of the card's region.
MIN_SOLIDITY = 0.9
#: Card detection: largest median colour saturation ``(max - min) / max`` of raw DN (a grey
#: card under daylight through a typical Bayer camera: 0.1-0.3; soil 0.3, leaves > 0.5).
MAX_CARD_SATURATION = 0.5


@dataclass(frozen=True)
class CardRegion:
    """The grey card found in an image.

    Attributes
    ----------
    mask : numpy.ndarray
        H x W bool, the card's usable pixels (its flat interior).
    box : tuple of int
        ``(x0, y0, x1, y1)`` bounding box of ``mask`` (px, end exclusive): what ``--roi``
        would take.
    area_px : int
        Pixels of ``mask``.
    spread : float
        Robust relative spread of the card's grey values (1.4826 MAD / median).
    saturation : float
        Median colour saturation ``(max - min) / max`` of its raw DN.
    """

    mask: np.ndarray
    box: tuple[int, int, int, int]
    area_px: int
    spread: float
    saturation: float


def find_grey_card(
    rgb: np.ndarray, full_scale: float | None = None
) -> tuple[CardRegion | None, str]:
    """Find a flat grey card in an RGB image.

    A pixel is *flat* when the coefficient of variation of the grey level in a
    ``w x w`` window (``w`` ~ 1/60 of the image's smaller side, at least 5 px) is at most
    ``t = max(2.5 x`` the image's 1st percentile of it, 0.5 %)``: the flattest pixels of
    the image set the noise level, the card is flat to within its noise, soil and leaves are
    textured. Flat, usable (not saturated, not black) pixels are grouped (4-connected, after a
    3 x 3 opening); a group is a card when it holds at least ``MIN_CARD_PX`` and
    ``MIN_CARD_SHARE`` of the image, is compact (solidity >= ``MIN_SOLIDITY``: soil's flat
    patches are ragged, 0.3-0.88 on the preset), uniform as a whole (its values' relative
    spread at most ``t``: soil's smooth patches drift by 5-13 %) and grey (median colour
    saturation at most ``MAX_CARD_SATURATION``). The largest card wins.

    Parameters
    ----------
    rgb
        ``H x W x 3`` image (R, G, B), digital numbers.
    full_scale
        Saturation level (DN); None = the dtype's maximum for integers, the image's maximum
        for floats.

    Returns
    -------
    (CardRegion or None, str)
        The card, or None and why (naming what was found instead).
    """
    img = np.asarray(rgb)
    if full_scale is None:
        full_scale = (
            float(np.iinfo(img.dtype).max)
            if np.issubdtype(img.dtype, np.integer)
            else float(np.nanmax(img))
        )
    a = img[..., :3].astype(np.float32)
    H, W = a.shape[:2]
    g = a.mean(axis=2)
    w = max(5, int(round(min(H, W) / 60)) | 1)
    mu = cv2.blur(g, (w, w))
    sd = np.sqrt(np.maximum(cv2.blur(g * g, (w, w)) - mu * mu, 0.0))
    cv = sd / np.maximum(mu, 1e-6)
    ok = np.all(a < SATURATED_SHARE * full_scale, axis=2) & np.all(
        a > BLACK_SHARE * full_scale, axis=2
    )
    min_area = max(MIN_CARD_PX, MIN_CARD_SHARE * H * W)
    sat_mask = np.any(a >= SATURATED_SHARE * full_scale, axis=2).astype(np.uint8)
    if int(sat_mask.sum()) >= min_area:
        n, _, st, _ = cv2.connectedComponentsWithStats(sat_mask, connectivity=4)
        big = int(st[1:, cv2.CC_STAT_AREA].max()) if n > 1 else 0
        if big >= min_area:
            i = 1 + int(np.argmax(st[1:, cv2.CC_STAT_AREA]))
            x, y, bw, bh = (int(v) for v in st[i, :4])
            saturated = (
                f"; a saturated region of {big} px at {x},{y},{x + bw},{y + bh}: {OVEREXPOSED}"
            )
        else:
            saturated = ""
    else:
        saturated = ""
    if not ok.any():
        return None, "every pixel is saturated or black" + saturated
    t = max(2.5 * float(np.percentile(cv[ok], 1)), 0.005)
    flat = ((cv <= t) & ok).astype(np.uint8)
    flat = cv2.morphologyEx(flat, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    n, lab, st, _ = cv2.connectedComponentsWithStats(flat, connectivity=4)
    best: CardRegion | None = None
    seen = []
    for i in np.argsort(-st[1:, cv2.CC_STAT_AREA])[:20] + 1:
        area = int(st[i, cv2.CC_STAT_AREA])
        if area < min_area:
            break
        m = lab == i
        contours, _ = cv2.findContours(
            m.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE
        )
        hull = cv2.convexHull(np.vstack(contours))
        solidity = area / max(float(cv2.contourArea(hull)), 1.0)
        vals = g[m]
        med = float(np.median(vals))
        spread = 1.4826 * float(np.median(np.abs(vals - med))) / max(med, 1e-6)
        px = a[m]
        sat = float(np.median((px.max(axis=1) - px.min(axis=1)) / np.maximum(px.max(axis=1), 1e-6)))
        x, y, bw, bh = (int(v) for v in st[i, :4])
        seen.append(
            f"{area} px at {x},{y},{x + bw},{y + bh} (solidity {solidity:.2f}, spread "
            f"{100 * spread:.1f} %, saturation {sat:.2f})"
        )
        if solidity < MIN_SOLIDITY or spread > t or sat > MAX_CARD_SATURATION:
            continue
        inner = cv2.erode(m.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
        if inner.sum() < MIN_CARD_PX:
            continue
        ys, xs = np.nonzero(inner)
        box = (int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1)
        best = CardRegion(inner, box, int(inner.sum()), spread, sat)
        break
    if best is not None:
        return best, ""
    why = (
        f"no flat, uniform, compact grey region of >= {min_area:.0f} px (flat: local "
        f"variation <= {100 * t:.1f} %)"
    )
    if seen:
        why += "; largest flat regions: " + "; ".join(seen[:3])
    return None, why + saturated


def card_gains(
    rgb: np.ndarray,
    roi: tuple[int, int, int, int] | None = None,
    full_scale: float | None = None,
) -> tuple[float, float, float]:
    """R, G, B response of one grey-card image (G = 1); see :func:`card_measurement`."""
    return card_measurement(rgb, roi, full_scale)[0]


def card_measurement(
    rgb: np.ndarray,
    roi: tuple[int, int, int, int] | None = None,
    full_scale: float | None = None,
) -> tuple[tuple[float, float, float], tuple[int, int, int, int], int]:
    """R, G, B response of one grey-card image (G = 1), the region read and its size.

    Parameters
    ----------
    rgb
        ``H x W x 3`` image (R, G, B), digital numbers.
    roi
        ``(x0, y0, x1, y1)`` pixels of the card (end exclusive); None = the card found by
        :func:`find_grey_card`.
    full_scale
        Saturation level (DN); pixels with a channel at or above it are left out. None =
        the dtype's maximum for integer images, no limit for float images.

    Returns
    -------
    gains : tuple of float
        Median DN of R, G and B over the usable card pixels, divided by green's.
    box : tuple of int
        The region read (``roi``, or the found card's bounding box).
    n_px : int
        Card pixels read.

    Raises
    ------
    CalibrationError
        ``bad_shape`` (not RGB), ``bad_roi`` (empty or outside the image), ``no_card``
        (no ``roi`` and no card found: the reason and the fix ``--roi``),
        ``roi_not_uniform`` (``roi`` not on a uniform card: grey values spread by more
        than ``MAX_ROI_SPREAD``), ``card_unusable`` (fewer than half of the region's pixels
        usable: saturated or black, or no card and a large saturated region).
    """
    img = np.asarray(rgb)
    if img.ndim != 3 or img.shape[2] < 3:
        raise CalibrationError("bad_shape", f"expected an H x W x 3 RGB image, got {img.shape}")
    h, w = img.shape[:2]
    if full_scale is None and np.issubdtype(img.dtype, np.integer):
        full_scale = float(np.iinfo(img.dtype).max)
    if roi is None:
        card, why = find_grey_card(img, full_scale)
        if card is None:
            raise CalibrationError(
                "card_unusable" if OVEREXPOSED in why else "no_card",
                f"no grey card found ({why}). Fix: image a flat grey card filling a good "
                "part of the frame, in daylight, not saturated; or give --roi X0,Y0,X1,Y1 "
                "(pixels of the card, end exclusive)",
            )
        px = img[..., :3][card.mask].astype(np.float64)
        roi = card.box
    else:
        x0, y0, x1, y1 = (int(v) for v in roi)
        if not (0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h):
            raise CalibrationError(
                "bad_roi", f"region {roi} is empty or outside the {w} x {h} image"
            )
        px = img[y0:y1, x0:x1, :3].reshape(-1, 3).astype(np.float64)
        grey = px.mean(axis=1)
        med = float(np.median(grey))
        spread = 1.4826 * float(np.median(np.abs(grey - med))) / max(med, 1e-9)
        if spread > MAX_ROI_SPREAD:
            raise CalibrationError(
                "roi_not_uniform",
                f"region {x0},{y0},{x1},{y1} is not uniform (grey values spread by "
                f"{100 * spread:.1f} % > {100 * MAX_ROI_SPREAD:.0f} %): is it on the card? "
                "Give the card's pixels as --roi, or leave --roi out to find the card",
            )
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
    gains = tuple(float(v / med[1]) for v in med)
    return gains, tuple(int(v) for v in roi), int(usable.sum())  # type: ignore[return-value]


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
        File name -> ``(gains, box, n_px)`` of that image (:func:`card_measurement`).

    Raises
    ------
    CalibrationError
        ``missing_rig``, ``unknown_camera``, ``not_rgb``, ``no_images``, ``unreadable`` and
        those of :func:`card_gains` (naming the file).
    """
    rig_path = Path(rig_path)
    rig = load_rig_toml(rig_path)
    gains, per_image = white_balance_rig(rig, rig_path, images, camera, roi)
    if write:
        table = camera_table(rig, camera, rig_path)
        table["channel_gains"] = list(gains)
        write_rig_toml(rig_path, rig)
    return gains, per_image


def white_balance_rig(
    rig: dict,
    rig_path: str | Path,
    images: Sequence[str | Path],
    camera: str,
    roi: tuple[int, int, int, int] | None = None,
) -> tuple[tuple[float, float, float], dict[str, tuple[tuple[float, float, float], tuple, int]]]:
    """:func:`white_balance_files` on a rig already in memory; nothing is written and
    ``rig`` is not modified (set ``channel_gains`` to the returned gains).

    Parameters
    ----------
    rig
        The ``rig.toml`` content.
    rig_path
        The rig file's path, for the messages.
    images, camera, roi
        As :func:`white_balance_files`.

    Returns
    -------
    gains, per_image
        As :func:`white_balance_files`.
    """
    rig_path = Path(rig_path)
    table = camera_table(rig, camera, rig_path)
    if table.get("kind") != "rgb":
        raise CalibrationError(
            "not_rgb", f"camera {camera!r} in {rig_path} is {table.get('kind')!r}, not rgb"
        )
    bits = table.get("bit_depth")
    full = float(2**bits - 1) if bits else None
    per_image: dict[str, tuple] = {}
    for f in resolve_images(images, camera):
        try:
            per_image[f.name] = card_measurement(read_target_image(f), roi, full)
        except CalibrationError as exc:
            raise CalibrationError(exc.reason, f"{f}: {exc.message}") from exc
    all_gains = [m[0] for m in per_image.values()]
    gains = tuple(round(float(v), 4) for v in np.median(all_gains, axis=0))
    return gains, per_image  # type: ignore[return-value]


def white_balance(
    images: Annotated[
        list[Path], typer.Argument(help="Grey-card images, folders or globs", show_default=False)
    ],
    camera: Annotated[str, typer.Option("--camera", help="RGB sensor name in rig.toml")],
    rig: Annotated[Path, typer.Option("--rig", help="rig.toml to update")],
    roi: Annotated[
        str | None,
        typer.Option(
            help="Card region x0,y0,x1,y1 in pixels (end exclusive) [default: the card is "
            "found in each image]"
        ),
    ] = None,
    write: Annotated[bool, typer.Option("--write/--dry-run", help="Rewrite rig.toml")] = True,
) -> None:
    """An RGB camera's channel_gains (relative reflectance for Excess Red) from a grey card.

    Images of a flat grey card in daylight, not saturated. The card is found in each image
    (the largest flat, uniform, grey region) unless --roi gives it; an image without a card
    is refused with the fix. Protocol and output: docs/calibration.md.
    """
    try:
        box = tuple(int(v) for v in roi.split(",")) if roi else None
        if box is not None and len(box) != 4:
            raise CalibrationError("bad_roi", f"--roi {roi}: give x0,y0,x1,y1")
        gains, per_image = white_balance_files(images, camera, rig, box, write)  # type: ignore[arg-type]
        box_given = box is not None
    except (CalibrationError, ValueError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc
    for name, (g, box, n_px) in per_image.items():
        where = "--roi" if box_given else "card found"
        typer.echo(
            f"{name}: R {g[0]:.4f}  G {g[1]:.4f}  B {g[2]:.4f}  ({where} at "
            f"{','.join(map(str, box))}, {n_px} px)"
        )
    where = f"written to {rig}" if write else "dry run, rig.toml unchanged"
    typer.echo(f"{camera}: channel_gains = {list(gains)} ({len(per_image)} images; {where})")
