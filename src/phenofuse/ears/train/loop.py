"""Training of EarNet: the thesis' semi-supervised recipe, seeded, ONNX export.

Stages (each optional after the first):

1. train on the labelled sets (simulator tiles, labelled real images);
2. pseudo-label unlabelled images with the stage-1 model (boxes scoring >= ``pseudo_conf``,
   boxes between ``pseudo_low`` and ``pseudo_conf`` become ignore regions) and retrain on
   labelled + pseudo-labelled;
3. fine-tune on a small own labelled set at a lower learning rate.

The loss is the centre heat-map focal loss + 2 x GIoU on the boxes + the ear-mask loss
(binary cross-entropy + soft Dice on the stride-4 ear share) of the crops whose set has
masks. Every epoch logs the losses and, when validation sets are given, box precision /
recall / F1 at IoU 0.5 (ignore regions respected) and the pixel F1 of the ear mask
(probability >= 0.5) as JSON lines.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from phenofuse.ears.merge import nms
from phenofuse.ears.metrics import detection_scores, match_with_ignore
from phenofuse.ears.train.data import (
    LabelledImage,
    encode_targets,
    load_folder,
    mask_target,
    random_sample,
)
from phenofuse.ears.train.model import EarNet, ExportWrapper, export_onnx

log = logging.getLogger(__name__)

__all__ = [
    "StageConfig",
    "TrainConfig",
    "detect_tensor",
    "evaluate_sets",
    "mask_loss",
    "mask_probability",
    "train_model",
]


@dataclass
class StageConfig:
    """One training stage: data (folders and sampling weights), iterations, learning rate."""

    name: str
    sets: list[str]
    weights: list[float] | None = None
    iterations: int = 600
    lr: float = 2e-3


@dataclass
class TrainConfig:
    """The whole recipe."""

    stages: list[StageConfig]
    val_sets: list[str] = field(default_factory=list)
    unlabelled: list[str] = field(default_factory=list)
    pseudo_conf: float = 0.5
    pseudo_low: float = 0.2
    crop: int = 384
    batch: int = 8
    seed: int = 0
    threads: int = 2
    eval_every: int = 200
    init: str | None = None
    conf_threshold: float = 0.3
    nms_iou: float = 0.45
    mask_weight: float = 1.0


def focal_heat_loss(logit: torch.Tensor, heat: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """CenterNet's penalty-reduced focal loss (alpha 2, beta 4), per ear."""
    p = torch.sigmoid(logit).clamp(1e-4, 1 - 1e-4)
    pos = (heat >= 0.999).float()
    neg = (1 - pos) * weight
    pos_loss = -torch.log(p) * (1 - p) ** 2 * pos
    neg_loss = -torch.log(1 - p) * p**2 * (1 - heat) ** 4 * neg
    n = pos.sum().clamp(min=1.0)
    return (pos_loss.sum() + neg_loss.sum()) / n


def giou_loss(pred: torch.Tensor, target: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """GIoU loss between the ltrb log-distance maps, weighted per cell."""
    if w.sum() <= 0:
        return pred.sum() * 0.0
    dp, dt = torch.exp(pred), torch.exp(target)
    ap = (dp[:, 0] + dp[:, 2]) * (dp[:, 1] + dp[:, 3])
    at = (dt[:, 0] + dt[:, 2]) * (dt[:, 1] + dt[:, 3])
    iw = torch.minimum(dp[:, 0], dt[:, 0]) + torch.minimum(dp[:, 2], dt[:, 2])
    ih = torch.minimum(dp[:, 1], dt[:, 1]) + torch.minimum(dp[:, 3], dt[:, 3])
    inter = iw * ih
    union = ap + at - inter
    iou = inter / union
    cw = torch.maximum(dp[:, 0], dt[:, 0]) + torch.maximum(dp[:, 2], dt[:, 2])
    chh = torch.maximum(dp[:, 1], dt[:, 1]) + torch.maximum(dp[:, 3], dt[:, 3])
    enclose = cw * chh
    giou = iou - (enclose - union) / enclose
    w = w[:, 0]
    return ((1 - giou) * w).sum() / w.sum()


def mask_loss(logit: torch.Tensor, target: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Binary cross-entropy + soft Dice of the ear-mask logits, over crops with ``w`` = 1."""
    if w.sum() <= 0:
        return logit.sum() * 0.0
    sel = w > 0
    lg, t = logit[sel], target[sel]
    bce = torch.nn.functional.binary_cross_entropy_with_logits(lg, t)
    p = torch.sigmoid(lg)
    dice = 1 - (2 * (p * t).sum() + 1.0) / (p.sum() + t.sum() + 1.0)
    return bce + dice


def _batch(items, weights, cfg: TrainConfig, rng: np.random.Generator):
    xs, hs, ws, bs, bws, ms, mws = [], [], [], [], [], [], []
    for _ in range(cfg.batch):
        k = int(rng.choice(len(items), p=weights))
        img, boxes, ign, mask = random_sample(items[k], cfg.crop, rng)
        h, w, b, bw = encode_targets(boxes, ign, cfg.crop)
        m, mw = mask_target(mask, cfg.crop)
        xs.append(img)
        hs.append(h)
        ws.append(w)
        bs.append(b)
        bws.append(bw)
        ms.append(m)
        mws.append(np.float32(mw))
    return [torch.from_numpy(np.stack(a)) for a in (xs, hs, ws, bs, bws, ms, mws)]


@torch.no_grad()
def _forward(net: EarNet, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The exported outputs of a uint8 RGB image (sides padded to a multiple of 16 with grey):
    YOLOv8-layout ``(5, N)`` and the H x W ear probability (stride-4 map, bilinear)."""
    import cv2

    net.eval()
    h, w = rgb.shape[:2]
    ph, pw = (-h) % 16, (-w) % 16
    x = np.pad(rgb, ((0, ph), (0, pw), (0, 0)), constant_values=114).astype(np.float32) / 255
    out, prob = ExportWrapper(net)(torch.from_numpy(x.transpose(2, 0, 1)[None].copy()))
    full = cv2.resize(prob[0, 0].numpy(), (w + pw, h + ph), interpolation=cv2.INTER_LINEAR)
    return out[0].numpy(), full[:h, :w]


def _boxes(out: np.ndarray, shape: tuple[int, ...], conf: float, iou: float) -> np.ndarray:
    """Boxes (N, 5) from a ``(5, N)`` output: threshold, clip to the image, NMS."""
    h, w = shape[:2]
    keep = out[4] >= conf
    cx, cy, bw, bh, s = out[:, keep]
    boxes = np.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2, s], 1)
    boxes[:, [0, 2]] = boxes[:, [0, 2]].clip(0, w)
    boxes[:, [1, 3]] = boxes[:, [1, 3]].clip(0, h)
    return nms(boxes, iou, 1000)


def detect_tensor(net: EarNet, rgb: np.ndarray, conf: float, iou: float) -> np.ndarray:
    """Boxes (N, 5) of a uint8 RGB image (sides padded to a multiple of 16) with NMS."""
    return _boxes(_forward(net, rgb)[0], rgb.shape, conf, iou)


def mask_probability(net: EarNet, rgb: np.ndarray) -> np.ndarray:
    """float32 H x W ear probability of a uint8 RGB image (the stride-4 map, bilinear)."""
    return _forward(net, rgb)[1]


def evaluate_sets(net: EarNet, sets: dict[str, list[LabelledImage]], cfg: TrainConfig) -> dict:
    """Precision / recall / F1 per validation set (whole images, no tiling), and the pixel F1
    of the ear mask (probability >= 0.5 against ear share >= 0.5) on sets with masks."""
    out = {}
    for name, items in sets.items():
        tp = fp = fn = 0
        mtp = mfp = mfn = 0
        for it in items:
            raw, prob = _forward(net, it.rgb)  # one pass for boxes and mask
            pred = _boxes(raw, it.rgb.shape, cfg.conf_threshold, cfg.nms_iou)
            a, b, c = match_with_ignore(pred, it.boxes, it.ignore)
            tp, fp, fn = tp + a, fp + b, fn + c
            if it.mask is not None:
                pm, tm = prob >= 0.5, it.mask >= 128
                mtp += int((pm & tm).sum())
                mfp += int((pm & ~tm).sum())
                mfn += int((~pm & tm).sum())
        s = detection_scores(tp, fp, fn)
        s = {k: None if v != v else round(v, 4) for k, v in s.items()}  # NaN -> null
        out[name] = {"tp": tp, "fp": fp, "fn": fn, **s}
        if mtp + mfp + mfn:
            out[name]["mask_f1"] = round(2 * mtp / (2 * mtp + mfp + mfn), 4)
    return out


def pseudo_label(net: EarNet, folders: Sequence[str], cfg: TrainConfig) -> list[LabelledImage]:
    """Unlabelled images with the model's confident boxes as labels (ignore = uncertain)."""
    from phenofuse.ears.datasets import find_images
    from phenofuse.ears.train.data import _read_rgb

    out = []
    for f in folders:
        for p in find_images(f):
            rgb = _read_rgb(p)
            pred = detect_tensor(net, rgb, cfg.pseudo_low, cfg.nms_iou)
            sure = pred[:, 4] >= cfg.pseudo_conf
            out.append(LabelledImage(p.stem, rgb, pred[sure, :4], pred[~sure, :4]))
    return out


def _lr(it: int, total: int, base: float, warm: int = 50) -> float:
    if it < warm:
        return base * (it + 1) / warm
    return base * 0.5 * (1 + math.cos(math.pi * (it - warm) / max(1, total - warm)))


def _run_stage(net, items, weights, stage: StageConfig, cfg, val, rng, log_file, t0, ckpt):
    params = [p for p in net.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=stage.lr, weight_decay=1e-4)
    net.train()
    running = []
    for it in range(stage.iterations):
        for g in opt.param_groups:
            g["lr"] = _lr(it, stage.iterations, stage.lr)
        x, heat, w, box, bw, mt, mw = _batch(items, weights, cfg, rng)
        logit, pbox, mlogit = net(x)
        lh = focal_heat_loss(logit, heat, w)
        lb = giou_loss(pbox, box, bw)
        lm = mask_loss(mlogit, mt, mw)
        loss = lh + 2.0 * lb + cfg.mask_weight * lm
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 10.0)
        opt.step()
        running.append((lh.item(), lb.item(), lm.item()))
        last = it + 1 == stage.iterations
        if (it + 1) % 25 == 0 or last:
            rec = {
                "stage": stage.name,
                "iteration": it + 1,
                "heat_loss": round(float(np.mean([r[0] for r in running])), 4),
                "box_loss": round(float(np.mean([r[1] for r in running])), 4),
                "mask_loss": round(float(np.mean([r[2] for r in running])), 4),
                "lr": round(opt.param_groups[0]["lr"], 6),
                "seconds": round(time.time() - t0, 1),
            }
            running = []
            if (it + 1) % cfg.eval_every == 0 or last:
                torch.save(net.state_dict(), ckpt)
                if val:
                    rec["val"] = evaluate_sets(net, val, cfg)
                    net.train()
            log.info(json.dumps(rec))
            if log_file is not None:
                with open(log_file, "a") as fh:
                    fh.write(json.dumps(rec) + "\n")


def train_model(cfg: TrainConfig, out_onnx: str | Path, log_file: str | Path | None = None) -> dict:
    """Run the recipe, export ``out_onnx`` (1024 x 1024 input) and return the final metrics."""
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    rng = np.random.default_rng(cfg.seed)
    net = EarNet(pretrained=cfg.init is None)
    if cfg.init is not None:  # warm start from an earlier run's weights (.pt state dict)
        missing, unexpected = net.load_state_dict(
            torch.load(cfg.init, map_location="cpu"), strict=False
        )
        new = ("mask_up.", "lat4.", "mask_neck.", "mask.")
        if unexpected or any(not k.startswith(new) for k in missing):
            raise ValueError(f"{cfg.init}: not EarNet weights (missing {missing[:3]}...)")
        if missing:  # weights from before the mask head: it starts untrained
            log.info("%s has no mask head: it starts from scratch", cfg.init)
    val = {Path(v).name: load_folder(v) for v in cfg.val_sets}
    cache: dict[str, list[LabelledImage]] = {}
    t0 = time.time()
    out_onnx = Path(out_onnx)
    for si, stage in enumerate(cfg.stages):
        sets = []
        for s in stage.sets:
            if s == "@pseudo":
                sets.append(pseudo_label(net, cfg.unlabelled, cfg))
            else:
                if s not in cache:
                    cache[s] = load_folder(s)
                sets.append(cache[s])
        sw = stage.weights or [1.0] * len(sets)
        items = [it for group in sets for it in group]
        weights = np.concatenate(
            [np.full(len(g), w / max(1, len(g))) for g, w in zip(sets, sw, strict=True)]
        )
        weights = weights / weights.sum()
        ckpt = out_onnx.with_suffix(".last.pt")
        _run_stage(net, items, weights, stage, cfg, val, rng, log_file, t0, ckpt)
        torch.save(net.state_dict(), out_onnx.with_suffix(f".stage{si}.pt"))
    final = evaluate_sets(net, val, cfg) if val else {}
    export_onnx(net, str(out_onnx))
    meta = {"config": asdict(cfg), "val": final, "seconds": round(time.time() - t0, 1)}
    out_onnx.with_suffix(".json").write_text(json.dumps(meta, indent=2))
    return meta
