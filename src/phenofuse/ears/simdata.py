"""Labelled ear images from the simulator (training data and held-out ground truth).

An ear counts as *labelled* when enough of it is visible to be recognised: at least
``min_visible_px`` pixels at full resolution (scaled by the resolution factor squared).
Ears with fewer visible pixels (a hidden ear's tip between two leaves) are *ignore* boxes:
a detection on one is neither a true nor a false positive, and missing one is not a miss,
as COCO's ``iscrowd`` regions. The dataset layout is YOLO's (``images/``, ``labels/`` with
``class cx cy w h`` normalised lines): class 0 = ear, class 1 = ignore region.

Images are written exactly as the runner feeds the detector: the linear 12-bit RGB scaled
to uint8 (:func:`phenofuse.ears.count.to_uint8`), cut into the configured tiles and
resized to the detector's input (the thesis' 2 x 2 grid of 1280 x 1024 quarters ->
1024 x 1024).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from phenofuse.ears.count import to_uint8
from phenofuse.ears.tiling import make_tiles, tile_image
from phenofuse.geometry import PinholeCamera
from phenofuse.params.ears import EarParams

__all__ = [
    "MIN_VISIBLE_PX",
    "SimEarImage",
    "ear_boxes",
    "simulated_ear_images",
    "sim_conditions",
    "write_yolo_dataset",
]

MIN_VISIBLE_PX = 800
"""Visible pixels (at full resolution, 2560 x 2048) for an ear to be labelled."""


@dataclass(frozen=True)
class SimEarImage:
    """One simulated RGB image with its ear truth.

    Attributes
    ----------
    name : str
        Unique stem (seed, stage, sky).
    rgb : numpy.ndarray
        uint16 H x W x 3 12-bit linear RGB as the camera writes it.
    boxes : numpy.ndarray
        float64 (N, 4) ``x0, y0, x1, y1`` (pixel edges) of labelled ears.
    ignore : numpy.ndarray
        float64 (M, 4) boxes of barely visible ears (ignore regions).
    ear_mask : numpy.ndarray
        bool H x W, every visible ear pixel.
    ear_depth_m : float
        Median camera distance of the labelled ears' pixels (m).
    in_frame : int
        Ears of the scene whose rachis centre projects inside the image (hidden ones too).
    centre_depth_m : float
        Median camera distance of those ears' centres (m): with ``in_frame``, the frame's
        true ear density is ``in_frame / footprint(centre_depth_m)``.
    depth : numpy.ndarray
        float32 H x W true depth of the visible surface (m), a perfect stereo depth map.
    conditions : dict
        Stage (BBCH), cloudiness, awns, seed, resolution scale.
    """

    name: str
    rgb: np.ndarray
    boxes: np.ndarray
    ignore: np.ndarray
    ear_mask: np.ndarray
    ear_depth_m: float
    in_frame: int
    centre_depth_m: float
    depth: np.ndarray
    conditions: dict


def ear_boxes(
    ear_id: np.ndarray, min_visible_px: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Boxes of the visible ears of an instance raster.

    Parameters
    ----------
    ear_id
        int H x W, ear instance per pixel, -1 none.
    min_visible_px
        Visible pixels for a labelled ear; fewer -> ignore box.

    Returns
    -------
    boxes, ignore, ids
        float64 (N, 4) and (M, 4) ``x0, y0, x1, y1`` at pixel edges, and the N labelled ids.
    """
    sel = ear_id >= 0
    if not sel.any():
        z = np.zeros((0, 4))
        return z, z.copy(), np.zeros(0, int)
    from phenofuse.simulate.truth import instance_boxes

    cnt, x0, y0, x1, y1 = instance_boxes(ear_id, int(ear_id.max()) + 1)
    all_boxes = np.stack([x0, y0, x1 + 1, y1 + 1], axis=1).astype(np.float64)
    present = cnt > 0
    keep = present & (cnt >= min_visible_px)
    ids = np.flatnonzero(keep)
    return all_boxes[keep], all_boxes[present & ~keep], ids


def sim_conditions(n: int, seed: int) -> list[dict]:
    """Spread ``n`` captures over heading -> maturity, sky and awns (deterministic).

    Stages cycle through BBCH 55-89, cloudiness through clear / thin cloud / overcast, awns
    alternate; ``seed + i`` seeds capture i.
    """
    rng = np.random.default_rng(seed)
    stages = np.linspace(55.0, 89.0, n) + rng.uniform(-2.0, 2.0, n)
    rng.shuffle(stages)
    clouds = [0.0, 0.4, 0.95]
    return [
        {
            "stage_bbch": float(np.clip(stages[i], 52.0, 92.0)),
            "cloudiness": clouds[i % 3],
            "awns": bool((i // 3) % 2),
            "seed": int(seed + i),
        }
        for i in range(n)
    ]


def simulated_ear_images(
    conditions: list[dict], resolution_scale: float = 1.0, camera: str = "rgb_left"
) -> Iterator[SimEarImage]:
    """Render one RGB camera per condition and yield the image with its ear truth."""
    from phenofuse.simulate import simulate_capture
    from phenofuse.simulate.params import SimulationParams
    from phenofuse.simulate.truth import ear_centre_depths

    for c in conditions:
        p = SimulationParams()
        p.scene.awns = bool(c.get("awns", False))
        cap = simulate_capture(
            stage_bbch=c["stage_bbch"],
            cloudiness=c["cloudiness"],
            resolution_scale=resolution_scale,
            seed=c["seed"],
            sensors=[camera],
            correspondence=False,
            params=p,
        )
        r = cap.renders[camera]
        boxes, ignore, ids = ear_boxes(r.ear_id, MIN_VISIBLE_PX * resolution_scale**2)
        lab = np.isin(r.ear_id, ids)
        depth = float(np.median(r.depth[lab])) if lab.any() else float("nan")
        cam = PinholeCamera.from_config(camera, cap.rig.cameras[camera])
        zc = ear_centre_depths(cap.scene, cam)
        name = (
            f"sim{c['seed']:05d}_bbch{c['stage_bbch']:.0f}_c{c['cloudiness']:.2f}"
            f"{'_awned' if c.get('awns') else ''}"
        )
        yield SimEarImage(
            name=name,
            rgb=cap.images[camera],
            boxes=boxes,
            ignore=ignore,
            ear_mask=r.ear_id >= 0,
            ear_depth_m=depth,
            in_frame=len(zc),
            centre_depth_m=float(np.median(zc)) if len(zc) else float("nan"),
            depth=r.depth.astype(np.float32),
            conditions={**c, "resolution_scale": resolution_scale},
        )


def _tile_boxes(boxes: np.ndarray, x0: int, y0: int, w: int, h: int, sx: float, sy: float):
    """Boxes clipped to a tile, in resized-tile pixels; ones with < 40 % inside dropped."""
    if len(boxes) == 0:
        return np.zeros((0, 4))
    b = boxes.copy()
    b[:, [0, 2]] -= x0
    b[:, [1, 3]] -= y0
    area = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    c = b.copy()
    c[:, [0, 2]] = np.clip(c[:, [0, 2]], 0, w)
    c[:, [1, 3]] = np.clip(c[:, [1, 3]], 0, h)
    inside = (c[:, 2] - c[:, 0]) * (c[:, 3] - c[:, 1])
    keep = inside >= 0.4 * np.maximum(area, 1e-9)
    c = c[keep]
    c[:, [0, 2]] *= sx
    c[:, [1, 3]] *= sy
    return c


def _yolo_lines(boxes: np.ndarray, cls: int, w: float, h: float) -> list[str]:
    out = []
    for x0, y0, x1, y1 in boxes:
        out.append(
            f"{cls} {(x0 + x1) / 2 / w:.6f} {(y0 + y1) / 2 / h:.6f} "
            f"{(x1 - x0) / w:.6f} {(y1 - y0) / h:.6f}"
        )
    return out


def write_yolo_dataset(
    images: Iterator[SimEarImage], out: str | Path, params: EarParams | None = None
) -> int:
    """Write simulated images as detector tiles in YOLO layout (class 1 = ignore region).

    Besides ``images/`` (JPEG, quality 95) and ``labels/``, ``masks/<stem>.png`` holds each
    tile's ear mask (every visible ear pixel, awns not included) as the ear share of each
    resized-tile pixel, 0-255: the target of the model's mask output.

    Returns the number of tiles written. The default cuts the thesis grid (2 x 2 quarters
    resized to the detector input): the tiling rule's training scale is measured on it.
    """
    params = params or EarParams(tiling="grid")
    out = Path(out)
    for sub in ("images", "labels", "masks"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    n = 0
    for im in images:
        u8, _ = to_uint8(im.rgb, 12)
        for k, t in enumerate(make_tiles(u8.shape, params)):
            tile = tile_image(u8, t)
            th, tw = tile.shape[:2]
            win = (t.x0, t.y0, t.width, t.height, 1 / t.scale_x, 1 / t.scale_y)
            lines = _yolo_lines(_tile_boxes(im.boxes, *win), 0, tw, th)
            lines += _yolo_lines(_tile_boxes(im.ignore, *win), 1, tw, th)
            stem = f"{im.name}_t{k}"
            cv2.imwrite(
                str(out / "images" / f"{stem}.jpg"),
                cv2.cvtColor(tile, cv2.COLOR_RGB2BGR),
                [cv2.IMWRITE_JPEG_QUALITY, 95],
            )
            (out / "labels" / f"{stem}.txt").write_text("\n".join(lines) + ("\n" if lines else ""))
            share = tile_image(im.ear_mask.astype(np.float32), t)
            cv2.imwrite(str(out / "masks" / f"{stem}.png"), np.round(share * 255).astype(np.uint8))
            n += 1
    return n


def evaluate_simulated(
    images: list[SimEarImage],
    detector,
    params: EarParams | None = None,
    hfov_deg: float = 44.3,
    vfov_deg: float = 33.6,
    depth: list[np.ndarray] | None = None,
) -> dict:
    """Box, count, mask and density accuracy of the ear stage on simulated images.

    Boxes are scored at IoU 0.5 with the ignore regions of :func:`ear_boxes`; the count
    error compares the junction-corrected count with the labelled ears; the mask F1 is
    pixel-level against every visible ear pixel; the density error compares Eq. 9 at the
    given depth maps (default: none, the configured distance) with the frame's true density
    (every ear whose centre is in the image, hidden ones too, over the footprint at their
    median centre depth).

    Returns
    -------
    dict
        ``overall`` (tp, fp, fn, precision, recall, f1, count error, mask F1, density
        error) and ``images`` (the same per image, with the conditions).
    """
    from phenofuse.ears.count import ears_capture
    from phenofuse.ears.density import footprint_m2
    from phenofuse.ears.metrics import detection_scores, mask_pixel_metrics, match_with_ignore

    params = params or EarParams()
    rows = []
    tot = np.zeros(3, int)
    mask_counts = np.zeros(4, np.int64)
    for k, im in enumerate(images):
        d = None if depth is None else depth[k]
        res = ears_capture(
            im.rgb, detector, params, d, hfov_deg=hfov_deg, vfov_deg=vfov_deg, bit_depth=12
        )
        tp, fp, fn = match_with_ignore(res.boxes, im.boxes, im.ignore)
        tot += (tp, fp, fn)
        pm = mask_pixel_metrics(res.mask, im.ear_mask)
        mask_counts += [pm["tp"], pm["fp"], pm["fn"], pm["tn"]]
        n_true = len(im.boxes)
        true_density = im.in_frame / footprint_m2(im.centre_depth_m, hfov_deg, vfov_deg)
        rows.append(
            {
                "name": im.name,
                **im.conditions,
                "tp": tp,
                "fp": fp,
                "fn": fn,
                "f1": detection_scores(tp, fp, fn)["f1"],
                "count": res.corrected_count,
                "true_count": n_true,
                "in_frame": im.in_frame,
                "count_error": (res.corrected_count - n_true) / max(n_true, 1),
                "mask_f1": pm["f1"],
                "density_m2": res.density.density_m2,
                "true_density_m2": true_density,
                "density_error": (res.density.density_m2 - true_density) / max(true_density, 1e-9),
                "distance_source": res.density.source,
            }
        )
    tp, fp, fn = (int(v) for v in tot)
    s = detection_scores(tp, fp, fn)
    mtp, mfp, mfn, _ = (int(v) for v in mask_counts)
    overall = {
        "tp": tp,
        "fp": fp,
        "fn": fn,
        "precision": s["precision"],
        "recall": s["recall"],
        "f1": s["f1"],
        "count_error_mean_abs": float(np.mean([abs(r["count_error"]) for r in rows])),
        "count_error_total": float(
            (sum(r["count"] for r in rows) - sum(r["true_count"] for r in rows))
            / max(1, sum(r["true_count"] for r in rows))
        ),
        "mask_f1": 2 * mtp / max(1, 2 * mtp + mfp + mfn),
        "density_error_mean_abs": float(np.mean([abs(r["density_error"]) for r in rows])),
    }
    return {"overall": overall, "images": rows}
