"""``phenofuse simulate``: the typer command (registered by the CLI owner)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def simulate(
    out: Annotated[Path, typer.Option("--out", help="Campaign folder to write")],
    preset: Annotated[str, typer.Option("--preset", help="small | trial | calibration")] = "small",
    seed: Annotated[int, typer.Option("--seed", help="Seed of every random draw")] = 0,
) -> None:
    """Simulate a synthetic campaign of the thesis rig over wheat micro-plots.

    Writes campaign.toml, rig.toml, captures.csv, plots.csv, weather.csv, references.csv,
    panel.toml, the images, the ILS spectra and a truth/ folder (see docs/simulator.md).
    """
    from phenofuse.simulate.campaign import simulate_campaign

    path = simulate_campaign(out, preset=preset, seed=seed)
    typer.echo(f"wrote {path}")
