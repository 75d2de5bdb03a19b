"""The calibration report of ``phenofuse calibrate all``: one self-contained HTML page.

Per camera: the recovered values beside the previous ones (``fx fy cx cy``, distortion,
``position_mm``, ``rotation_deg``, the stereo baseline, ``channel_gains``, ``c1``) with
their standard deviations where the fit gives them; the reprojection error of every view
(bar chart, the views dropped by a second pass and those where the target was not found
named); the DDTM residuals per distance (px and mm on the target); the response curves
with their samples; the grey-card region read on a thumbnail of each white-balance image;
and every quality figure checked against its threshold (:data:`THRESHOLDS`: pass / warn,
stated on the page and in docs/calibration.md#calibrate-all).

The page reuses the campaign report's style sheet and helpers
(:mod:`phenofuse.report.html`, :func:`phenofuse.report.figures.png_bytes`); its figures
(matplotlib, Agg) are inlined as PNG data URIs, so the one file is the whole report.
"""

from __future__ import annotations

import base64
import math
import os
import tempfile
from dataclasses import dataclass
from datetime import datetime
from html import escape
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

    from phenofuse.calibrate.cli_all import AllRun
    from phenofuse.calibrate.cli_ddtm import SlaveResult
    from phenofuse.calibrate.poses import PoseResult

__all__ = ["THRESHOLDS", "Check", "Threshold", "quality_checks", "render_report", "write_report"]


# ------------------------------------------------------------------------------ thresholds
@dataclass(frozen=True)
class Threshold:
    """A pass / warn rule of the report.

    Attributes
    ----------
    label : str
        What is measured.
    limit : float
        The bar, in ``unit``.
    unit : str
        ``px``, ``%``, ``mm``, ``deg`` or ``""``.
    sense : str
        ``max``: pass when the value is at most ``limit``; ``min``: at least.
    applies : str
        Which steps it is applied to.
    why : str
        Where the bar comes from.
    """

    label: str
    limit: float
    unit: str
    sense: str
    applies: str
    why: str

    def passes(self, value: float) -> bool:
        """Whether ``value`` meets the bar (NaN does not)."""
        if not math.isfinite(value):
            return False
        return value <= self.limit if self.sense == "max" else value >= self.limit

    def text(self) -> str:
        """``<= 0.5 px``."""
        return f"{'<=' if self.sense == 'max' else '>='} {self.limit:g}{_unit(self.unit)}"


def _unit(unit: str) -> str:
    """`` px`` (a leading space), or nothing."""
    return f" {unit}" if unit else ""


#: The report's pass / warn rules (a warn is not a refusal: the refusals are the commands').
THRESHOLDS: dict[str, Threshold] = {
    "reprojection_rms_px": Threshold(
        "RMS reprojection error",
        0.5,
        "px",
        "max",
        "intrinsics, thermal intrinsics, stereo (each camera), poses (master and slave)",
        "corners and disk centroids are found to about 0.1 px (preset 0.03-0.15 px, thesis "
        "0.11-0.4 px); beyond 0.5 px a view is blurred or misdetected, or the lens model "
        "does not fit",
    ),
    "focal_sd_pct": Threshold(
        "standard deviation of fx and fy",
        0.5,
        "%",
        "max",
        "intrinsics, thermal intrinsics",
        "the command refuses above 1 % (the views do not constrain the focal length); 0.5 % "
        "scales a 1.5-m canopy distance by 7 mm (preset: 0.15-0.16 %)",
    ),
    "principal_sd_px": Threshold(
        "standard deviation of cx and cy",
        1.0,
        "px",
        "max",
        "intrinsics, thermal intrinsics",
        "1 px of principal point turns the camera by 0.12° at fx 461 px, 3 mm on a canopy "
        "1.5 m away (preset: 0.31-0.64 px)",
    ),
    "pose_sd_mm": Threshold(
        "standard deviation of a lateral (x, y) position component",
        0.5,
        "mm",
        "max",
        "poses",
        "the command refuses above 1 mm (PoseFitParams.max_sigma_mm; preset 0.06-0.13 mm)",
    ),
    "pose_sd_deg": Threshold(
        "standard deviation of a rotation component",
        0.05,
        "deg",
        "max",
        "poses",
        "the command refuses above 0.1°; 0.05° moves a slave by 1.3 mm on a canopy 1.5 m away",
    ),
    "ddtm_rms_px": Threshold(
        "DDTM RMS error over all centroids",
        0.5,
        "px",
        "max",
        "ddtm (each slave)",
        "a fraction of a master pixel, as the registration needs; preset 0.11-0.23 px",
    ),
    "ddtm_used_pct": Threshold(
        "share of the listed distances used by the DDTM",
        75.0,
        "%",
        "min",
        "ddtm (each slave)",
        "calibrate ddtm flags fewer than 3/4 (MIN_USED_SHARE)",
    ),
    "response_r2": Threshold(
        "R² of the response fit",
        0.999,
        "",
        "min",
        "response (each camera)",
        "a linear sensor through the origin fits the panel samples to R² 0.99999 on the "
        "preset; below 0.999 a target is mislocated or shaded, or samples saturate",
    ),
    "wb_spread_pct": Threshold(
        "spread of the per-image gains (largest - smallest, R and B)",
        1.0,
        "%",
        "max",
        "white balance (each RGB camera)",
        "the card's colour does not change between images of one light; more means a "
        "shadow, a reflection or another region read",
    ),
}


@dataclass(frozen=True)
class Check:
    """One quality figure against its threshold."""

    camera: str
    step: str
    key: str
    value: float

    @property
    def threshold(self) -> Threshold:
        """The rule applied."""
        return THRESHOLDS[self.key]

    @property
    def verdict(self) -> str:
        """``pass`` or ``warn``."""
        return "pass" if self.threshold.passes(self.value) else "warn"

    def value_text(self) -> str:
        """The value with its unit."""
        digits = 5 if self.key == "response_r2" else 3
        return f"{self.value:.{digits}g}{_unit(self.threshold.unit)}"

    def describe(self) -> str:
        """``ms490 intrinsics: RMS reprojection error 0.62 px (pass <= 0.5 px)``."""
        return (
            f"{self.camera} {self.step}: {self.threshold.label} {self.value_text()} (pass "
            f"{self.threshold.text()})"
        )


def quality_checks(run: AllRun) -> list[Check]:
    """Every quality figure of the steps that calibrated something, with its verdict."""
    out: list[Check] = []
    for step in run.done:
        if step.kind in ("intrinsics", "thermal"):
            cr = step.result
            (cam,) = cr.cameras
            f, sd = cr.cameras[cam], cr.std_px.get(cam, {})
            out.append(Check(cam, step.kind, "reprojection_rms_px", cr.result.rms_px))
            if sd:
                focal = max(sd["fx"] / f["fx"], sd["fy"] / f["fy"]) * 100
                out.append(Check(cam, step.kind, "focal_sd_pct", focal))
                out.append(Check(cam, step.kind, "principal_sd_px", max(sd["cx"], sd["cy"])))
        elif step.kind == "stereo":
            res = step.result.result
            for cam, side in zip(step.result.cameras, (res.left, res.right), strict=True):
                out.append(Check(cam, "stereo", "reprojection_rms_px", side.rms_px))
        elif step.kind == "poses":
            pr = step.result
            for cam, res in pr.results.items():
                worst = max(res.rms_master_px, res.rms_slave_px)
                out.append(Check(cam, "poses", "reprojection_rms_px", worst))
                lateral = float(np.max(res.sigma_position_mm[:2]))
                out.append(Check(cam, "poses", "pose_sd_mm", lateral))
                out.append(
                    Check(cam, "poses", "pose_sd_deg", float(np.max(res.sigma_rotation_deg)))
                )
        elif step.kind == "ddtm":
            for r in step.result:
                if r.fit is None or r.refused:
                    continue
                out.append(Check(r.camera, "ddtm", "ddtm_rms_px", r.fit.rmse_px))
                used = 100.0 * len(r.fit.distances_m) / max(len(r.listed), 1)
                out.append(Check(r.camera, "ddtm", "ddtm_used_pct", used))
        elif step.kind == "response":
            for cam, fit in step.result["fits"].items():
                out.append(Check(cam, "response", "response_r2", fit.r2))
        elif step.kind == "white_balance":
            (cam,) = step.cameras
            g = np.array([m[0] for m in step.result["per_image"].values()], float)
            if len(g) < 2:
                continue
            med = np.median(g, axis=0)
            spread = float(np.max((g.max(axis=0) - g.min(axis=0))[[0, 2]] / med[[0, 2]])) * 100
            out.append(Check(cam, "white balance", "wb_spread_pct", spread))
    return out


# ------------------------------------------------------------------------------ figures
def _data_uri(fig_or_image: Figure | np.ndarray) -> str:
    """A PNG data URI of a figure or an RGB uint8 image."""
    from phenofuse.report.figures import png_bytes

    return "data:image/png;base64," + base64.b64encode(png_bytes(fig_or_image)).decode("ascii")


def _short(name: str, camera: str) -> str:
    """An image name without extension and camera (``ms_view_05_ms800.tif`` -> ``ms_view_05``)."""
    stem = Path(name).stem
    for token in (f"_{camera}", camera):
        if stem.endswith(token) and len(stem) > len(token):
            return stem[: -len(token)].rstrip("_-")
    return stem


def reprojection_figure(
    camera: str,
    what: str,
    per_view_px: dict[str, float],
    dropped_px: dict[str, float],
    rejected: list[str],
    rms_px: float,
) -> Figure:
    """Bar chart of each view's mean reprojection error (px): used views blue, views the
    second pass dropped red (their first-pass RMS), views without the target named under
    the axis; the overall RMS and the pass bar as lines."""
    from matplotlib.figure import Figure

    lim = THRESHOLDS["reprojection_rms_px"].limit
    names = list(per_view_px) + list(dropped_px)
    vals = list(per_view_px.values()) + list(dropped_px.values())
    colours = ["C0"] * len(per_view_px) + ["C3"] * len(dropped_px)
    fig = Figure(figsize=(7.6, 3.0), layout="constrained")
    ax = fig.subplots()
    x = np.arange(len(names))
    ax.bar(x, vals, color=colours, width=0.75)
    ax.axhline(lim, color="C1", ls="--", lw=1, label=f"pass: RMS <= {lim:g} px")
    ax.axhline(rms_px, color="0.3", ls=":", lw=1, label=f"RMS {rms_px:.3f} px")
    ax.set_xticks(x, [_short(n, camera) for n in names], rotation=60, fontsize=7, ha="right")
    ax.set_ylabel("mean error (px)")
    ax.set_ylim(0, max(lim * 1.15, max(vals, default=0) * 1.1))
    title = f"{camera}: {what}, {len(per_view_px)} views"
    if dropped_px:
        title += f"; red: dropped ({', '.join(_short(n, camera) for n in dropped_px)})"
    ax.set_title(title, fontsize="small")
    if rejected:
        ax.text(
            0.01,
            0.97,
            "target not found: " + ", ".join(_short(n, camera) for n in rejected),
            transform=ax.transAxes,
            fontsize=7,
            va="top",
            color="C3",
        )
    ax.legend(fontsize="x-small", loc="upper right")
    return fig


def pose_figure(camera: str, res: PoseResult) -> Figure:
    """Per-view RMS reprojection error of the master and the slave in the joint pose fit
    (px); dropped views red, views without the target named."""
    from matplotlib.figure import Figure

    lim = THRESHOLDS["reprojection_rms_px"].limit
    views = list(res.per_view_px)
    m = np.array([res.per_view_px[v][0] for v in views], float)
    s = np.array([res.per_view_px[v][1] for v in views], float)
    fig = Figure(figsize=(7.6, 3.0), layout="constrained")
    ax = fig.subplots()
    x = np.arange(len(views))
    ax.bar(x - 0.2, m, 0.4, label=f"master {res.master}", color="0.6")
    cols = ["C3" if v in res.dropped else "C0" for v in views]
    ax.bar(x + 0.2, s, 0.4, label=f"slave {camera}", color=cols)
    ax.axhline(lim, color="C1", ls="--", lw=1, label=f"pass <= {lim:g} px")
    ax.set_xticks(x, views, rotation=60, fontsize=7, ha="right")
    ax.set_ylabel("RMS error (px)")
    ax.set_ylim(0, max(lim * 1.15, float(np.nanmax(np.r_[m, s, 0])) * 1.1))
    title = f"{camera} pose: {len(res.views)} views"
    if res.dropped:
        title += f"; red: dropped ({', '.join(res.dropped)})"
    ax.set_title(title, fontsize="small")
    if res.missing:
        ax.text(
            0.01,
            0.97,
            "target not found: " + ", ".join(res.missing),
            transform=ax.transAxes,
            fontsize=7,
            va="top",
            color="C3",
        )
    ax.legend(fontsize="x-small", loc="upper right", ncols=3)
    return fig


def ddtm_figure(r: SlaveResult, master: str) -> Figure:
    """A slave's DDTM error per distance: RMS and largest (master px, left axis), RMS on
    the target (mm, right axis); dropped distances marked on the axis."""
    from matplotlib.figure import Figure

    f = r.fit
    lim = THRESHOLDS["ddtm_rms_px"].limit
    fig = Figure(figsize=(7.6, 3.0), layout="constrained")
    ax = fig.subplots()
    ax.plot(f.distances_m, f.reprojection_rmse_px, "o-", ms=3, color="C0", label="RMS (px)")
    ax.plot(
        f.distances_m, f.reprojection_max_px, "^", ms=3, color="C0", alpha=0.5, label="largest (px)"
    )
    ax.axhline(lim, color="C1", ls="--", lw=1, label=f"pass: RMS <= {lim:g} px")
    if r.dropped:
        ax.plot(
            [d for d, _ in r.dropped],
            [0] * len(r.dropped),
            "x",
            color="C3",
            ms=8,
            clip_on=False,
            label="dropped",
        )
    ax.set_xlabel("target distance (m)")
    ax.set_ylabel("error (master px)")
    top = max(lim * 1.15, float(np.max(f.reprojection_max_px, initial=0)) * 1.1)
    ax.set_ylim(0, top)
    ax2 = ax.twinx()
    ax2.plot(f.distances_m, r.rms_mm, "s--", ms=3, color="C2", label="RMS on the target (mm)")
    ax2.set_ylabel("RMS on the target (mm)", color="C2")
    ax2.set_ylim(0, max(float(np.max(r.rms_mm, initial=0)) * 1.3, 0.1))
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, fontsize="x-small", loc="upper left", ncols=3)
    ax.set_title(
        f"DDTM {r.camera} -> {master}: {len(f.distances_m)} of {len(r.listed)} distances, "
        f"RMS {f.rmse_px:.3f} px",
        fontsize="small",
    )
    return fig


def card_thumbnail(path: Path, box: tuple[int, int, int, int], width: int = 320) -> np.ndarray:
    """An RGB thumbnail of a grey-card image with the region read drawn (yellow box)."""
    import cv2

    from phenofuse.calibrate.rigfile import read_target_image
    from phenofuse.report.figures import rgb_image

    img = read_target_image(path)
    rgb = rgb_image(img if img.ndim == 3 else np.dstack([img] * 3))
    scale = min(1.0, width / rgb.shape[1])
    if scale < 1.0:
        size = (width, max(1, round(rgb.shape[0] * scale)))
        rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
    x0, y0, x1, y1 = (int(round(v * scale)) for v in box)
    rgb = np.ascontiguousarray(rgb)
    cv2.rectangle(rgb, (x0, y0), (max(x0, x1 - 1), max(y0, y1 - 1)), (255, 220, 0), 2)
    return rgb


# ------------------------------------------------------------------------------ html
def _e(x: object) -> str:
    """Escaped text (None: empty)."""
    return escape("" if x is None else str(x))


def _v(x: float | None, digits: int = 4) -> str:
    """A number, or an en dash when missing."""
    if x is None or not math.isfinite(float(x)):
        return "–"
    return f"{float(x):.{digits}f}"


def _badge(verdict: str) -> str:
    """A coloured label (pass / warn / a step status)."""
    cls = {"pass": "ok", "warn": "warning", "done": "ok", "partial": "warning"}.get(verdict)
    cls = cls or ("error" if verdict == "refused" else "info")
    return f'<span class="sev {cls}">{_e(verdict)}</span>'


def _img(src: str, alt: str, caption: str, wide: bool = False) -> str:
    """A figure with its caption."""
    cls = ' class="wide"' if wide else ""
    return (
        f'<figure{cls}><img src="{src}" alt="{_e(alt)}" loading="eager">'
        f"<figcaption>{_e(caption)}</figcaption></figure>"
    )


def _checks_table(checks: list[Check], table_id: str) -> str:
    """The quality checks of one camera."""
    if not checks:
        return ""
    rows = "".join(
        f"<tr><td>{_e(c.step)}</td><td>{_e(c.threshold.label)}</td>"
        f'<td class="num">{_e(c.value_text())}</td><td>{_e(c.threshold.text())}</td>'
        f"<td>{_badge(c.verdict)}</td></tr>"
        for c in checks
    )
    return (
        f'<table id="{table_id}"><thead><tr><th>step</th><th>quality figure</th><th>value</th>'
        f"<th>pass if</th><th>verdict</th></tr></thead><tbody>{rows}</tbody></table>"
    )


def _values_rows(run: AllRun, cam: str) -> list[tuple[str, str, float | None, float | None, str]]:
    """(quantity, unit, previous, new, sd text) of what the steps changed for ``cam``."""
    old = run.before.get("cameras", {}).get(cam, {})
    new = run.rig.get("cameras", {}).get(cam, {})
    sd_px: dict[str, float] = {}
    sig_pos = sig_rot = None
    for step in run.done:
        if step.kind in ("intrinsics", "thermal") and cam in step.cameras:
            sd_px = step.result.std_px.get(cam, {})
        if step.kind == "poses" and cam in step.result.results:
            res = step.result.results[cam]
            sig_pos, sig_rot = res.sigma_position_mm, res.sigma_rotation_deg
    rows: list[tuple[str, str, float | None, float | None, str]] = []

    def add(label, unit, a, b, sd=""):
        if a is None and b is None:
            return
        if a is not None and b is not None and abs(float(a) - float(b)) < 1e-12 and not sd:
            return
        rows.append((label, unit, a, b, sd))

    for k in ("fx", "fy", "cx", "cy"):
        sd = f"{sd_px[k]:.3f}" if k in sd_px else ""
        if k in ("fx", "fy") and sd and new.get(k):
            sd += f" ({100 * sd_px[k] / new[k]:.2f} %)"
        add(k, "px", old.get(k), new.get(k), sd)
    od, nd = old.get("distortion", [0.0] * 5), new.get("distortion", [0.0] * 5)
    for i, k in enumerate(("k1", "k2", "p1", "p2", "k3")):
        a = od[i] if i < len(od) else 0.0
        b = nd[i] if i < len(nd) else 0.0
        if a != b:
            rows.append((k, "", a, b, ""))
    for key, unit, sig in (("position_mm", "mm", sig_pos), ("rotation_deg", "deg", sig_rot)):
        a, b = old.get(key), new.get(key)
        if a is None or b is None or list(a) == list(b):
            continue
        for i, ax in enumerate("xyz"):
            sd = f"{float(sig[i]):.3f}" if sig is not None else ""
            rows.append((f"{key.split('_')[0]} {ax}", unit, a[i], b[i], sd))
    a, b = old.get("channel_gains"), new.get("channel_gains")
    if b is not None and (a is None or list(a) != list(b)):
        for i, ch in ((0, "R"), (2, "B")):
            rows.append((f"channel gain {ch}", "", a[i] if a else None, b[i], ""))
    a, b = old.get("response_coefficients"), new.get("response_coefficients")
    if b is not None and (a is None or list(a) != list(b)):
        rows.append(("response c1", "DN / (J m⁻²)", a[0] if a else None, b[0], ""))
    return rows


def _values_table(run: AllRun, cam: str) -> str:
    """The camera's previous and recovered values."""
    rows = _values_rows(run, cam)
    if not rows:
        return '<p class="note">No value of this camera changed.</p>'
    body = []
    for label, unit, a, b, sd in rows:
        digits = 6 if label.startswith(("k", "p")) and len(label) == 2 else 4
        if label == "response c1":
            digits = 1
        change = "" if a is None or b is None else f"{float(b) - float(a):+.{digits}f}"
        body.append(
            f'<tr><td>{_e(label)}</td><td>{_e(unit)}</td><td class="num">{_v(a, digits)}</td>'
            f'<td class="num"><b>{_v(b, digits)}</b></td><td class="num">{_e(change)}</td>'
            f'<td class="num">{_e(sd)}</td></tr>'
        )
    return (
        f'<table id="values-{_e(cam)}"><thead><tr><th>quantity</th><th>unit</th>'
        "<th>previous</th><th>recovered</th><th>change</th><th>standard deviation</th>"
        f"</tr></thead><tbody>{''.join(body)}</tbody></table>"
    )


def _stereo_block(run: AllRun) -> str:
    """The stereo baseline beside the previous one."""
    steps = [s for s in run.step("stereo") if s.status == "done"]
    if not steps:
        return ""
    sr = steps[0].result
    ln, rn = list(sr.cameras)

    def base(rig):
        cams = rig.get("cameras", {})
        if ln not in cams or rn not in cams:
            return None
        lp, rp = cams[ln].get("position_mm"), cams[rn].get("position_mm")
        if lp is None or rp is None:
            return None
        b = float(np.linalg.norm(np.subtract(rp, lp)))
        return b if b >= 1.0 else None

    old, new = base(run.before), 1000.0 * sr.result.baseline_m
    was = f"{old:.2f} mm" if old is not None else "not set (positions equal)"
    change = f" ({100 * (new / old - 1):+.2f} %)" if old else ""
    return (
        f"<h3>Stereo pair {_e(ln)} → {_e(rn)}</h3><p>baseline <b>{new:.2f} mm</b>{change}, "
        f"previously {_e(was)}; joint RMS {sr.result.rms_px:.3f} px over "
        f"{len(sr.result.used)} pairs (standard deviations: not given by the joint fit).</p>"
    )


def _camera_section(run: AllRun, cam: str, checks: list[Check]) -> str:
    """One camera: values, checks, reprojection and pose charts."""
    figs: list[str] = []
    for step in run.done:
        if step.kind in ("intrinsics", "thermal") and cam in step.cameras:
            res = step.result.result
            what = "intrinsics (chessboard)" if step.kind == "intrinsics" else "intrinsics (disks)"
            fig = reprojection_figure(
                cam, what, res.per_image_error_px, res.dropped, res.rejected, res.rms_px
            )
            figs.append(
                _img(
                    _data_uri(fig),
                    f"{cam} reprojection error per view",
                    f"{what}: mean reprojection error of each view (px); dropped by the second "
                    f"pass: {', '.join(res.dropped) or 'none'}; target not found: "
                    f"{', '.join(res.rejected) or 'none'}",
                )
            )
        if step.kind == "stereo" and cam in step.cameras:
            sr = step.result
            res = sr.result.left if cam == list(sr.cameras)[0] else sr.result.right
            fig = reprojection_figure(
                cam, "stereo", res.per_image_error_px, {}, sr.result.rejected, res.rms_px
            )
            figs.append(
                _img(
                    _data_uri(fig),
                    f"{cam} stereo reprojection error per pair",
                    f"stereo: mean reprojection error of each pair (px); pairs without the "
                    f"board in both views: {', '.join(sr.result.rejected) or 'none'}",
                )
            )
        if step.kind == "poses" and cam in step.result.results:
            res = step.result.results[cam]
            figs.append(
                _img(
                    _data_uri(pose_figure(cam, res)),
                    f"{cam} pose fit error per view",
                    f"poses: RMS error of each view in the joint fit (px); dropped: "
                    f"{', '.join(res.dropped) or 'none'}; target not found: "
                    f"{', '.join(res.missing) or 'none'}",
                )
            )
    kind = run.rig.get("cameras", {}).get(cam, {}).get("kind", "")
    master = " (master)" if cam == run.rig.get("master") else ""
    mine = [c for c in checks if c.camera == cam]
    warn = sum(c.verdict == "warn" for c in mine)
    verdict = _badge("warn") if warn else (_badge("pass") if mine else "")
    return (
        f'<section id="camera-{_e(cam)}"><h2>{_e(cam)} <span class="note">{_e(kind)}{master}'
        f"</span> {verdict}</h2>"
        + _values_table(run, cam)
        + _checks_table(mine, f"checks-{cam}")
        + (f'<div class="figs">{"".join(figs)}</div>' if figs else "")
        + "</section>"
    )


def _ddtm_section(run: AllRun) -> str:
    """Every slave's DDTM: summary, error per distance (figure and table)."""
    steps = [s for s in run.step("ddtm") if s.status in ("done", "partial")]
    if not steps:
        return ""
    master = run.rig.get("master", "ms800")
    figs, rows = [], []
    for r in steps[0].result:
        if r.fit is None or r.refused:
            rows.append(
                f"<tr><td>{_e(r.camera)}</td><td colspan=6>{_badge('refused')} "
                f"{_e(r.refused)}</td></tr>"
            )
            continue
        q = r.quality()
        figs.append(
            _img(
                _data_uri(ddtm_figure(r, master)),
                f"DDTM error per distance {r.camera}",
                f"{r.camera} -> {master}: RMS and largest error per distance (master px) and "
                f"RMS on the target (mm); dropped: "
                + ("; ".join(f"{d:g} m ({why})" for d, why in r.dropped) or "none"),
            )
        )
        geo = "–" if r.geometry_px is None else f"{r.geometry_px:.2f}"
        rows.append(
            f'<tr><td>{_e(r.camera)}</td><td class="num">{len(r.fit.distances_m)} / '
            f'{len(r.listed)}</td><td class="num">{q["rms_px"]:.3f}</td>'
            f'<td class="num">{q["rms_mm"]:.3f}</td><td class="num">{q["max_px"]:.3f}</td>'
            f'<td class="num">{geo}</td><td>{_e("; ".join(r.warnings))}</td></tr>'
        )
    per_distance = []
    for r in steps[0].result:
        if r.fit is None or r.refused:
            continue
        f = r.fit
        for d, n, e, w, mm in zip(
            f.distances_m,
            f.n_points,
            f.reprojection_rmse_px,
            f.reprojection_max_px,
            r.rms_mm,
            strict=True,
        ):
            per_distance.append(
                f'<tr><td>{_e(r.camera)}</td><td class="num">{d:.2f}</td><td class="num">{n}'
                f'</td><td class="num">{e:.3f}</td><td class="num">{w:.3f}</td>'
                f'<td class="num">{mm:.3f}</td></tr>'
            )
        for d, why in r.dropped:
            per_distance.append(
                f'<tr><td>{_e(r.camera)}</td><td class="num">{d:.2f}</td>'
                f"<td colspan=4>dropped: {_e(why)}</td></tr>"
            )
    return (
        f'<section id="ddtm"><h2>DDTM (slave → {_e(master)})</h2>'
        '<table id="ddtm-summary"><thead><tr><th>slave</th><th>distances used</th>'
        "<th>RMS px</th><th>RMS mm</th><th>largest px</th><th>vs the poses' geometry px</th>"
        f"<th>warnings</th></tr></thead><tbody>{''.join(rows)}</tbody></table>"
        f'<div class="figs">{"".join(figs)}</div>'
        "<details><summary>errors per distance</summary>"
        '<table id="ddtm-distances" class="sortable"><thead><tr><th>slave</th>'
        "<th>distance m</th><th>n</th><th>RMS px</th><th>largest px</th><th>RMS mm</th></tr>"
        f"</thead><tbody>{''.join(per_distance)}</tbody></table></details></section>"
    )


def _response_section(run: AllRun) -> str:
    """The response fits and their curves with the samples."""
    steps = [s for s in run.step("response") if s.status in ("done", "partial")]
    if not steps:
        return ""
    from phenofuse.calibrate.response import response_figure

    fits = steps[0].result["fits"]
    fig = response_figure(fits)
    rows = "".join(
        f'<tr><td>{_e(n)}</td><td class="num">{f.r2:.5f}</td><td class="num">{f.rmse_dn:.2f}'
        f'</td><td class="num">{f.n_samples}</td><td class="num">{f.n_dropped}</td>'
        f'<td class="code">{_e(", ".join(repr(float(c)) for c in f.curve.coefficients))}</td>'
        "</tr>"
        for n, f in fits.items()
    )
    failed = "".join(
        f"<li>{_badge('refused')} {_e(n)}: {_e(why)}</li>"
        for n, why in steps[0].result["failed"].items()
    )
    return (
        '<section id="response"><h2>Response curves</h2>'
        '<table id="response-fits"><thead><tr><th>camera</th><th>R²</th><th>RMSE DN</th>'
        "<th>samples</th><th>dropped</th><th>coefficients c1..cn (DN per (J m⁻²)^k)</th>"
        f"</tr></thead><tbody>{rows}</tbody></table>"
        + (f'<ul class="reasons">{failed}</ul>' if failed else "")
        + '<div class="figs">'
        + _img(
            _data_uri(fig),
            "response curves with their samples",
            "samples of the panel targets (exposure at lens, DN) and the fitted curve per "
            "camera; saturated samples are left out",
            wide=True,
        )
        + "</div></section>"
    )


def _white_balance_section(run: AllRun) -> str:
    """Each RGB camera's gains and its card images with the region read."""
    steps = [s for s in run.step("white_balance") if s.status == "done"]
    if not steps:
        return ""
    parts = []
    for step in steps:
        (cam,) = step.cameras
        by_name = {f.name: f for f in step.result["files"]}
        thumbs = []
        for name, (g, box, n_px) in step.result["per_image"].items():
            path = by_name.get(name)
            if path is None:
                continue
            thumbs.append(
                _img(
                    _data_uri(card_thumbnail(path, box)),
                    f"grey card region {name}",
                    f"{name}: card at {','.join(map(str, box))} ({n_px} px); R {g[0]:.4f} "
                    f"B {g[2]:.4f}",
                )
            )
        gains = step.result["gains"]
        parts.append(
            f"<h3>{_e(cam)}: channel_gains = {_e(list(gains))}</h3>"
            f'<div class="figs">{"".join(thumbs)}</div>'
        )
    return '<section id="white-balance"><h2>White balance</h2>' + "".join(parts) + "</section>"


def _steps_table(run: AllRun) -> str:
    """Every step with its status, inputs, reason and time."""
    rows = "".join(
        f"<tr><td>{k}</td><td>{_e(s.name)}</td><td>{_badge(s.status)}</td>"
        f"<td>{_e(s.inputs)}</td>"
        f'<td class="msg">{_e(s.reason)}'
        + (f"<br>fix: {_e(s.fix)}" if s.refused else "")
        + (f"<br>{_e('; '.join(s.warnings))}" if s.warnings else "")
        + f'</td><td class="num">{s.seconds:.1f}</td></tr>'
        for k, s in enumerate(run.steps, 1)
    )
    return (
        '<table id="steps"><thead><tr><th>#</th><th>step</th><th>status</th><th>inputs</th>'
        f"<th>notes</th><th>s</th></tr></thead><tbody>{rows}</tbody></table>"
    )


def _thresholds_table() -> str:
    """:data:`THRESHOLDS` as a table."""
    rows = "".join(
        f"<tr><td>{_e(t.label)}</td><td>{_e(t.text())}</td><td>{_e(t.applies)}</td>"
        f'<td class="msg">{_e(t.why)}</td></tr>'
        for t in THRESHOLDS.values()
    )
    return (
        '<table id="thresholds"><thead><tr><th>quality figure</th><th>pass if</th>'
        f"<th>applied to</th><th>why</th></tr></thead><tbody>{rows}</tbody></table>"
    )


def render_report(run: AllRun) -> str:
    """The report's HTML page (figures inlined)."""
    import phenofuse
    from phenofuse.report.html import render_page

    checks = quality_checks(run)
    warn = [c for c in checks if c.verdict == "warn"]
    touched = {c for s in run.done for c in s.cameras}
    cams = [c for c in run.rig.get("cameras", {}) if c in touched]
    facts = [
        ("Rig", str(run.rig_path)),
        ("Calibration folder", str(run.calibration_dir)),
        (
            "Steps",
            ", ".join(
                f"{sum(s.status == k for s in run.steps)} {k}"
                for k in ("done", "partial", "refused", "skipped", "not run")
                if any(s.status == k for s in run.steps)
            ),
        ),
        ("Quality", f"{len(checks) - len(warn)} pass, {len(warn)} warn"),
        ("Written", "yes" if run.written else "no (dry run or refused)"),
        ("Previous rig kept as", run.backup.name if run.backup else "–"),
    ]
    fact_html = "".join(
        f'<div><span class="k">{_e(k)}</span><span class="v">{_e(v)}</span></div>' for k, v in facts
    )
    toc = " ".join(f'<a href="#camera-{_e(c)}">{_e(c)}</a>' for c in cams)
    warn_html = (
        '<ul class="notes" id="warnings">'
        + "".join(f"<li>{_badge('warn')} {_e(c.describe())}</li>" for c in warn)
        + "</ul>"
        if warn
        else '<p id="warnings">Every quality figure passes.</p>'
    )
    head = (
        f"<h1>Calibration report — {_e(run.rig_path.name)}</h1>"
        f'<p class="lead">phenofuse calibrate all {_e(run.calibration_dir)} --rig '
        f"{_e(run.rig_path)}</p>"
        f'<div class="facts">{fact_html}</div><nav class="toc">{toc} <a href="#ddtm">DDTM</a> '
        '<a href="#response">response</a> <a href="#white-balance">white balance</a> '
        '<a href="#thresholds">thresholds</a></nav>'
        f"<h2>Steps</h2>{_steps_table(run)}<h2>Quality</h2>{warn_html}"
    )
    body = [head, _stereo_block(run)]
    body += [_camera_section(run, c, checks) for c in cams]
    body += [
        _ddtm_section(run),
        _response_section(run),
        _white_balance_section(run),
        f'<section id="thresholds-section"><h2 id="thresholds">Thresholds</h2>'
        f'{_thresholds_table()}<p class="note">A warn is not a refusal: the values were '
        "written; check the figure it names. Refusals are the commands' own rules "
        "(docs/calibration.md).</p></section>",
    ]
    generated = (
        f"Generated by phenofuse {phenofuse.__version__} on "
        f"{datetime.now().astimezone().strftime('%Y-%m-%d %H:%M %Z')}."
    )
    return render_page(f"{run.rig_path.name} — calibration report", body, generated)


def write_report(run: AllRun, path: str | Path) -> Path:
    """Write the report (atomically) and return its path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    page = render_report(run)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(page)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
