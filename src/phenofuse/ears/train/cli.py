"""``phenofuse ears simdata`` and ``phenofuse ears train``."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

err = Console(stderr=True)


def simdata(
    out: Annotated[Path, typer.Option("--out", help="Dataset folder (YOLO layout) to write")],
    n: Annotated[int, typer.Option("--n", help="Simulated captures (4 tiles each)")] = 60,
    seed: Annotated[int, typer.Option(help="Seed of the first capture")] = 1000,
    scale: Annotated[float, typer.Option(help="Resolution scale (1 = 2560 x 2048)")] = 1.0,
) -> None:
    """Render labelled ear tiles and their ear masks with the simulator (heading -> maturity,
    3 skies, awns)."""
    from phenofuse.ears.simdata import sim_conditions, simulated_ear_images, write_yolo_dataset

    conds = sim_conditions(n, seed)
    from rich.progress import track

    images = track(
        simulated_ear_images(conds, resolution_scale=scale),
        total=len(conds),
        description="rendering",
        console=err,
    )
    tiles = write_yolo_dataset(images, out)
    err.print(f"{tiles} tiles -> {out}")


def _set(spec: str) -> tuple[str, float]:
    path, _, w = spec.partition(":")
    return path, float(w) if w else 1.0


def train(
    data: Annotated[
        list[str],
        typer.Option("--data", help="Labelled folder, optionally :weight (repeatable)"),
    ],
    out: Annotated[Path, typer.Option("--out", help="ONNX file to write")],
    val: Annotated[list[str] | None, typer.Option("--val", help="Validation folder")] = None,
    unlabelled: Annotated[
        list[str] | None, typer.Option("--unlabelled", help="Images to pseudo-label (stage 2)")
    ] = None,
    finetune: Annotated[
        list[str] | None,
        typer.Option("--finetune", help="Own labelled folder[:weight] for the last stage"),
    ] = None,
    iterations: Annotated[int, typer.Option(help="Iterations of stage 1")] = 1200,
    pseudo_iterations: Annotated[int, typer.Option(help="Iterations of stage 2")] = 400,
    finetune_iterations: Annotated[int, typer.Option(help="Iterations of stage 3")] = 300,
    lr: Annotated[float, typer.Option(help="Peak learning rate of stage 1")] = 2e-3,
    crop: Annotated[int, typer.Option(help="Training crop side (px)")] = 256,
    batch: Annotated[int, typer.Option(help="Crops per iteration")] = 8,
    seed: Annotated[int, typer.Option(help="Seed of sampling and initialisation")] = 0,
    threads: Annotated[int, typer.Option(help="torch threads")] = 2,
    init: Annotated[
        Path | None, typer.Option(help="Start from these weights (a .pt of an earlier run)")
    ] = None,
    mask_weight: Annotated[
        float, typer.Option(help="Weight of the ear-mask loss (sets with masks/ only)")
    ] = 1.0,
) -> None:
    """Train the ear detector (thesis recipe) and export it to ONNX; needs phenofuse[train]."""
    try:
        from phenofuse.ears.train.loop import StageConfig, TrainConfig, train_model
    except ImportError as exc:
        err.print(
            f"[red]error[/]: training needs torch ({exc}); install with "
            "pip install 'phenofuse[train]'"
        )
        raise typer.Exit(2) from exc
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    sets = [_set(s) for s in data]
    stages = [StageConfig("labelled", [p for p, _ in sets], [w for _, w in sets], iterations, lr)]
    if unlabelled:
        stages.append(
            StageConfig(
                "pseudo",
                [p for p, _ in sets] + ["@pseudo"],
                [w for _, w in sets] + [sum(w for _, w in sets) / 2],
                pseudo_iterations,
                lr / 2,
            )
        )
    if finetune:
        ft = [_set(s) for s in finetune]
        stages.append(
            StageConfig(
                "finetune", [p for p, _ in ft], [w for _, w in ft], finetune_iterations, lr / 4
            )
        )
    cfg = TrainConfig(
        stages=stages,
        val_sets=list(val or []),
        unlabelled=list(unlabelled or []),
        crop=crop,
        batch=batch,
        seed=seed,
        threads=threads,
        init=str(init) if init else None,
        mask_weight=mask_weight,
    )
    meta = train_model(cfg, out, log_file=out.with_suffix(".log.jsonl"))
    print(json.dumps(meta["val"], indent=2))
    err.print(f"model -> {out}")
