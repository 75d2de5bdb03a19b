"""``phenofuse simulate``: the typer command (registered by the CLI owner)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def simulate(
    out: Annotated[Path, typer.Option("--out", help="Campaign folder to write")],
    preset: Annotated[
        str, typer.Option("--preset", help="small | trial | seasons | calibration")
    ] = "small",
    seed: Annotated[int, typer.Option("--seed", help="Seed of every random draw")] = 0,
    rig: Annotated[
        str,
        typer.Option("--rig", help="thesis | micasense | rgb_pair | rgb | no_ils | thermal_rgb"),
    ] = "thesis",
) -> None:
    """Simulate a synthetic campaign over wheat micro-plots, taken by the thesis rig or
    another simulated rig (--rig; see docs/simulator.md "Rigs").

    Writes campaign.toml, rig.toml, captures.csv, plots.csv, weather.csv, references.csv,
    panel.toml, the images, the ILS spectra (rigs with a spectrometer) and a truth/ folder
    (see docs/simulator.md).
    """
    from phenofuse.simulate.campaign import simulate_campaign
    from phenofuse.simulate.rig import RIGS

    if rig not in RIGS:
        raise typer.BadParameter(
            f"unknown rig {rig!r}: choose {', '.join(RIGS)}", param_hint="--rig"
        )
    path = simulate_campaign(out, preset=preset, seed=seed, rig=rig)
    typer.echo(f"wrote {path}")
