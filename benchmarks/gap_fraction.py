"""Nadir gap fraction of the simulated canopy against Beer-Lambert (docs/simulator.md).

For crop states spanning LAI 1.2-5.3 (BBCH stages x N treatments of the crop model) the
script builds the scene of capture positions over the thesis rig's footprint (as
``simulate_capture`` does) and measures, averaged over ``--seeds`` positions:

* LAI (mesh): one-sided area of the leaf triangles per ground area of the scene extent
  (m² m⁻²), to compare with the crop state's LAI;
* G(0): the leaf projection at nadir, Σ a |n_z| / Σ a over the leaf triangles;
* Ω: the clumping index −ln P0 / projected area (Nilson 1971);
* P0 nadir: the share of vertical rays (θ = 0, 5 mm grid) that reach the soil over the
  master camera's soil footprint (1.10 x 0.89 m), ± its sd over the positions; "leaves
  only": the same with the stems and ears removed;
* P0 master: the share of soil pixels in the first-hit labels of the master camera
  (``ms800``, ``truth/<capture>/ms800/labels.tif``), view zenith 0-24°;
* G·Ω: the apparent −ln(P0) / LAI (crop state's LAI), Beer-Lambert at θ = 0 (Monsi &
  Saeki 1953: P0 = exp(−G Ω LAI / cos θ)); field wheat gives 0.3-0.45.

Run ``python benchmarks/gap_fraction.py [--seeds N] [--scale S]``; it prints a Markdown
table.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from phenofuse.geometry import PinholeCamera
from phenofuse.simulate import scene as sc
from phenofuse.simulate.acquire import scene_extent
from phenofuse.simulate.campaign import full_rig
from phenofuse.simulate.crop import CropState, crop_state, tt_from_bbch
from phenofuse.simulate.gap import leaf_area_stats, nadir_gap_fraction
from phenofuse.simulate.params import SimulationParams
from phenofuse.simulate.render import Tracer, camera_rays
from phenofuse.simulate.rig import rig_config

#: (BBCH, N doses at tillering / stem elongation / flag leaf) of the measured states
STATES = [
    (30, (60, 60, 60)),
    (30, (100, 80, 80)),
    (32, (0, 0, 0)),
    (32, (60, 60, 60)),
    (37, (60, 60, 60)),
    (55, (0, 0, 0)),
    (39, (60, 60, 60)),
    (65, (60, 60, 60)),
]


def master_gap_fraction(scene: sc.Scene, tracer: Tracer, cam: PinholeCamera) -> float:
    """Share of the master camera's pixels whose first hit is soil (its truth labels)."""
    prim, *_ = tracer.intersect(cam.C.astype(np.float32), camera_rays(cam, distort=False))
    return float(np.mean((prim >= 0) & (scene.face_organ[np.maximum(prim, 0)] == sc.SOIL)))


def measure(crop: CropState, seed: int, scale: float = 0.25, scene: dict | None = None) -> dict:
    """Build one capture position's scene for ``crop`` and measure its gap fraction.

    ``scene`` overrides fields of :class:`~phenofuse.simulate.params.SceneParams`.
    """
    p = SimulationParams()
    p.scene = p.scene.model_copy(update=scene or {})
    extent = scene_extent(full_rig("thesis"), p.scene.camera_height_m, p.scene.margin_m)
    s = sc.build_scene(crop, extent, p.scene, seed)
    tracer = Tracer(s.vertices, s.faces)
    rig = rig_config("thesis", scale, sensors=["ms800"])
    cam = PinholeCamera.from_config("ms800", rig.cameras["ms800"])
    st = leaf_area_stats(s)
    return {
        "lai_mesh": st.lai_mesh,
        "g0": st.g0,
        "other_ai": st.stem_ear_area_index,
        "x_proj": st.projected_index,
        "p0_nadir": nadir_gap_fraction(s, tracer),
        "p0_master": master_gap_fraction(s, tracer, cam),
        "p0_leaves": nadir_gap_fraction(s, organs=(sc.LEAF,)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3, help="capture positions per state")
    ap.add_argument("--scale", type=float, default=0.25, help="master camera resolution scale")
    ap.add_argument("--states", default="", help="indices of STATES to run (e.g. 0,2,5)")
    ap.add_argument(
        "--set",
        nargs="*",
        default=[],
        help="SceneParams overrides key=JSON (leaf_bend_deg=55 tiller_lean_deg=[6,18])",
    )
    args = ap.parse_args()
    over = {k: json.loads(v) for k, v in (a.split("=", 1) for a in args.set)}
    states = [STATES[int(i)] for i in args.states.split(",")] if args.states else STATES
    print(
        "| BBCH | N (kgN/ha) | LAI (crop) | LAI (mesh) | stem+ear area index | G(0) | Ω "
        "| P0 nadir | P0 nadir, leaves only | G·Ω nadir | P0 master | G·Ω master "
        "| Beer-Lambert P0, G·Ω 0.3-0.45 |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for bbch, n in states:
        crop = crop_state(tt_from_bbch(bbch), n, "32-39-65")
        rows = [measure(crop, seed, args.scale, over) for seed in range(args.seeds)]
        m = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
        sd = float(np.std([r["p0_nadir"] for r in rows], ddof=1)) if len(rows) > 1 else 0.0
        gomega = -np.log(max(m["p0_nadir"], 1e-6)) / crop.lai
        gomega_m = -np.log(max(m["p0_master"], 1e-6)) / crop.lai
        omega = -np.log(max(m["p0_nadir"], 1e-6)) / m["x_proj"]
        lo, hi = np.exp(-0.45 * crop.lai), np.exp(-0.3 * crop.lai)
        print(
            f"| {bbch} | {'-'.join(str(int(x)) for x in n)} | {crop.lai:.2f} "
            f"| {m['lai_mesh']:.2f} | {m['other_ai']:.2f} | {m['g0']:.2f} | {omega:.2f} "
            f"| {m['p0_nadir']:.3f} ± {sd:.3f} | {m['p0_leaves']:.3f} | {gomega:.2f} "
            f"| {m['p0_master']:.3f} | {gomega_m:.2f} | {lo:.3f}-{hi:.3f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
