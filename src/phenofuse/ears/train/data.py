"""Training samples: YOLO-format folders, augmentation, centre-point targets.

A dataset folder holds ``images/`` and ``labels/`` (YOLO ``class cx cy w h`` normalised
lines; class 0 = ear, class 1 = ignore region, see :mod:`phenofuse.ears.simdata`), optionally
``masks/`` (one 8-bit PNG per image, the ear share of each pixel, 0-255: the target of the
mask output), or the images and a GWHD CSV (``labels.csv``) side by side. This module needs
no torch.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from phenofuse.ears.datasets import find_images, read_gwhd_csv

__all__ = [
    "BOX_UNIT",
    "MASK_STRIDE",
    "STRIDE",
    "LabelledImage",
    "encode_targets",
    "load_folder",
    "mask_target",
    "random_sample",
]

STRIDE = 8
"""Output stride of EarNet (px per heat-map cell)."""
MASK_STRIDE = 4
"""Output stride of EarNet's ear-mask map (px per cell)."""
BOX_UNIT = 16.0
"""Unit of the box log-distances (px)."""


@dataclass
class LabelledImage:
    """One training image (uint8 RGB) with ear and ignore boxes (x0, y0, x1, y1 px).

    ``mask`` is the uint8 H x W ear share of each pixel (0-255), None when the set has no
    masks (then the image adds nothing to the mask loss).
    """

    name: str
    rgb: np.ndarray
    boxes: np.ndarray
    ignore: np.ndarray
    mask: np.ndarray | None = None


def _read_rgb(path: Path) -> np.ndarray:
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError(f"{path}: not a readable image")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def load_folder(folder: str | Path) -> list[LabelledImage]:
    """Every labelled image of a YOLO folder or a GWHD folder (images + ``labels.csv``)."""
    folder = Path(folder)
    out = []
    csvs = sorted(folder.glob("*.csv"))
    if (folder / "labels").is_dir() and (folder / "images").is_dir():
        for img_path in find_images(folder / "images"):
            rgb = _read_rgb(img_path)
            h, w = rgb.shape[:2]
            lab = folder / "labels" / f"{img_path.stem}.txt"
            rows = np.loadtxt(lab, ndmin=2) if lab.is_file() and lab.stat().st_size else None
            boxes, ignore = np.zeros((0, 4)), np.zeros((0, 4))
            if rows is not None and len(rows):
                xyxy = np.stack(
                    [
                        (rows[:, 1] - rows[:, 3] / 2) * w,
                        (rows[:, 2] - rows[:, 4] / 2) * h,
                        (rows[:, 1] + rows[:, 3] / 2) * w,
                        (rows[:, 2] + rows[:, 4] / 2) * h,
                    ],
                    1,
                )
                boxes, ignore = xyxy[rows[:, 0] == 0], xyxy[rows[:, 0] == 1]
            mask = None
            mask_path = folder / "masks" / f"{img_path.stem}.png"
            if mask_path.is_file():
                mask = cv2.imread(str(mask_path), cv2.IMREAD_GRAYSCALE)
                if mask is None or mask.shape != rgb.shape[:2]:
                    raise ValueError(f"{mask_path}: not an 8-bit mask of {img_path.name}'s size")
            out.append(LabelledImage(img_path.stem, rgb, boxes, ignore, mask))
    elif csvs:
        labels = read_gwhd_csv(csvs[0])
        for name, lab in labels.items():
            path = folder / name
            if not path.is_file():
                hits = list(folder.rglob(name))
                if not hits:
                    continue
                path = hits[0]
            out.append(LabelledImage(Path(name).stem, _read_rgb(path), lab.boxes, np.zeros((0, 4))))
    else:
        raise ValueError(f"{folder}: neither labels/ (YOLO) nor a GWHD .csv")
    return out


def _photometric(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Gamma (linear camera output vs sRGB JPEG), gain, colour balance, blur, noise."""
    x = img.astype(np.float32) / 255.0
    gamma = rng.uniform(0.45, 1.15)
    x = np.power(np.clip(x, 0, 1), gamma)
    x = x * rng.uniform(0.6, 1.5) * rng.uniform(0.85, 1.15, 3)[None, None, :]
    if rng.random() < 0.3:
        gray = x.mean(axis=2, keepdims=True)
        x = gray + (x - gray) * rng.uniform(0.4, 1.3)
    if rng.random() < 0.25:
        k = int(rng.choice([3, 5]))
        x = cv2.GaussianBlur(x, (k, k), 0)
    if rng.random() < 0.3:
        x = x + rng.normal(0, rng.uniform(0.005, 0.03), x.shape).astype(np.float32)
    return np.clip(x, 0, 1).astype(np.float32)


def random_sample(
    item: LabelledImage, size: int, rng: np.random.Generator, scale_range=(0.6, 1.5)
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """A random ``size`` x ``size`` crop at a random scale, flipped/rotated, photometric.

    Returns float32 3 x size x size in [0, 1], ear boxes and ignore boxes in crop pixels, and
    the float32 size x size ear share in [0, 1] (None when the item has no mask).
    """
    s = float(np.exp(rng.uniform(*np.log(scale_range))))
    h, w = item.rgb.shape[:2]
    cw = min(w, int(round(size / s)))
    ch = min(h, int(round(size / s)))
    x0 = int(rng.integers(0, w - cw + 1))
    y0 = int(rng.integers(0, h - ch + 1))
    crop = item.rgb[y0 : y0 + ch, x0 : x0 + cw]
    sx, sy = size / cw, size / ch
    interp = cv2.INTER_AREA if sx < 1 else cv2.INTER_LINEAR
    crop = cv2.resize(crop, (size, size), interpolation=interp)
    mask = None
    if item.mask is not None:
        m = item.mask[y0 : y0 + ch, x0 : x0 + cw].astype(np.float32) / 255.0
        mask = cv2.resize(m, (size, size), interpolation=interp)

    def tf(b: np.ndarray, min_inside: float) -> np.ndarray:
        if len(b) == 0:
            return np.zeros((0, 4))
        b = b.copy()
        b[:, [0, 2]] = (b[:, [0, 2]] - x0) * sx
        b[:, [1, 3]] = (b[:, [1, 3]] - y0) * sy
        area = np.maximum((b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1]), 1e-9)
        c = np.clip(b, 0, size)
        inside = (c[:, 2] - c[:, 0]) * (c[:, 3] - c[:, 1])
        keep = (inside > 0) & (inside >= min_inside * area)
        return c[keep], c[(inside > 0) & ~keep]

    boxes, cut = tf(item.boxes, 0.45) if len(item.boxes) else (np.zeros((0, 4)), np.zeros((0, 4)))
    ign = tf(item.ignore, 0.0)[0] if len(item.ignore) else np.zeros((0, 4))
    ign = np.concatenate([ign, cut]) if len(cut) else ign
    if rng.random() < 0.5:
        crop = crop[:, ::-1]
        mask = None if mask is None else mask[:, ::-1]
        boxes = boxes[:, [2, 1, 0, 3]] * [-1, 1, -1, 1] + [size, 0, size, 0]
        ign = ign[:, [2, 1, 0, 3]] * [-1, 1, -1, 1] + [size, 0, size, 0]
    if rng.random() < 0.5:
        crop = crop[::-1]
        mask = None if mask is None else mask[::-1]
        boxes = boxes[:, [0, 3, 2, 1]] * [1, -1, 1, -1] + [0, size, 0, size]
        ign = ign[:, [0, 3, 2, 1]] * [1, -1, 1, -1] + [0, size, 0, size]
    if rng.random() < 0.5:  # transpose (with the flips: all 8 dihedral orientations)
        crop = crop.transpose(1, 0, 2)
        mask = None if mask is None else mask.T
        boxes = boxes[:, [1, 0, 3, 2]]
        ign = ign[:, [1, 0, 3, 2]]
    img = _photometric(np.ascontiguousarray(crop), rng)
    mask = None if mask is None else np.clip(mask, 0.0, 1.0).astype(np.float32)
    return img.transpose(2, 0, 1).copy(), boxes.reshape(-1, 4), ign.reshape(-1, 4), mask


def mask_target(mask: np.ndarray | None, size: int) -> tuple[np.ndarray, float]:
    """The ear-share target on the stride-4 grid and its weight (0 without a mask).

    Returns float32 ``(1, size / 4, size / 4)`` (area average of the crop's ear share) and
    1.0, or zeros and 0.0 when ``mask`` is None.
    """
    g = size // MASK_STRIDE
    if mask is None:
        return np.zeros((1, g, g), np.float32), 0.0
    return cv2.resize(mask, (g, g), interpolation=cv2.INTER_AREA)[None].astype(np.float32), 1.0


def encode_targets(
    boxes: np.ndarray, ignore: np.ndarray, size: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Centre-point targets on the stride-8 grid.

    Returns
    -------
    heat : float32 (1, G, G)
        Gaussian peaks (1 at each ear centre, sigma = box size / 6 per axis, CenterNet).
    weight : float32 (1, G, G)
        Loss weight of the heat map: 0 inside ignore boxes away from labelled ears.
    box : float32 (4, G, G)
        log(distance / 16 px) from the cell centre to the left, top, right, bottom edges of
        the ear owning the cell.
    box_w : float32 (1, G, G)
        Box-loss weight: the heat value where it exceeds 0.3, else 0.
    """
    g = size // STRIDE
    c = (np.arange(g) + 0.5) * STRIDE
    heat = np.zeros((g, g), np.float32)
    box = np.zeros((4, g, g), np.float32)
    weight = np.ones((g, g), np.float32)
    for x0, y0, x1, y1 in ignore:
        i0, i1 = int(max(0, np.floor(y0 / STRIDE))), int(min(g, np.ceil(y1 / STRIDE)))
        j0, j1 = int(max(0, np.floor(x0 / STRIDE))), int(min(g, np.ceil(x1 / STRIDE)))
        weight[i0:i1, j0:j1] = 0.0
    order = (
        np.argsort(-(boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])) if len(boxes) else []
    )
    for k in order:  # large first, small ears overwrite where they are the sharper peak
        x0, y0, x1, y1 = boxes[k]
        bw, bh = max(x1 - x0, 2.0), max(y1 - y0, 2.0)
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        sx, sy = max(bw / 6, 3.0), max(bh / 6, 3.0)
        jx = np.flatnonzero(np.abs(c - cx) < 3 * sx)
        iy = np.flatnonzero(np.abs(c - cy) < 3 * sy)
        if len(jx) == 0 or len(iy) == 0:
            continue
        gx = np.exp(-((c[jx] - cx) ** 2) / (2 * sx**2))
        gy = np.exp(-((c[iy] - cy) ** 2) / (2 * sy**2))
        gk = np.outer(gy, gx).astype(np.float32)
        # the exact centre cell gets 1
        ci, cj = int(np.clip(cy // STRIDE, 0, g - 1)), int(np.clip(cx // STRIDE, 0, g - 1))
        sub = heat[np.ix_(iy, jx)]
        own = gk > sub
        sub[own] = gk[own]
        heat[np.ix_(iy, jx)] = sub
        heat[ci, cj] = 1.0
        yy, xx = np.meshgrid(c[iy], c[jx], indexing="ij")
        d = np.stack([xx - x0, yy - y0, x1 - xx, y1 - yy])
        d = np.log(np.maximum(d, 1.0) / BOX_UNIT).astype(np.float32)
        for ch in range(4):
            bsub = box[ch][np.ix_(iy, jx)]
            bsub[own] = d[ch][own]
            box[ch][np.ix_(iy, jx)] = bsub
        box[:, ci, cj] = np.log(
            np.maximum([c[cj] - x0, c[ci] - y0, x1 - c[cj], y1 - c[ci]], 1.0) / BOX_UNIT
        )
        weight[np.ix_(iy, jx)] = np.maximum(weight[np.ix_(iy, jx)], (gk > 0.1).astype(np.float32))
    box_w = np.where(heat > 0.3, heat, 0.0).astype(np.float32)
    return heat[None], weight[None], box, box_w[None]
