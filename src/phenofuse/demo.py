"""``make demo``: build an example campaign, run the whole pipeline, say where things are."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

from rich.console import Console

from phenofuse.examples import tiny_campaign
from phenofuse.pipeline.runner import run_campaign


def main(argv: list[str] | None = None) -> int:
    """Write the demo campaign into the given folder (default ``demo``) and run it."""
    argv = sys.argv[1:] if argv is None else argv
    folder = Path(argv[0] if argv else "demo").resolve()
    console = Console(stderr=True)
    if folder.exists():
        shutil.rmtree(folder)
    example = Path(__file__).resolve().parents[2] / "examples" / "tiny"
    if (example / "campaign.toml").is_file():
        console.print(f"copying the example campaign {example} to {folder}")
        shutil.copytree(example, folder, ignore=shutil.ignore_patterns("results"))
        campaign = folder / "campaign.toml"
    else:
        console.print(f"writing an example campaign to {folder}")
        campaign = tiny_campaign(folder, n_captures=6, n_plots=3, seed=0)
    summary = run_campaign(campaign, console=console)
    out = summary.output_dir
    console.print(
        f"\n[bold]done[/]: {summary.n_captures} captures in {summary.duration_s:.1f} s\n"
        f"  campaign : {campaign}\n"
        f"  database : {out / 'results.duckdb'}\n"
        f"  traits   : {out / 'traits.parquet'}  {out / 'traits.csv'}\n"
        f"  per plot : {out / 'plots.parquet'}\n"
        f"  rasters  : {out / 'captures'}\n"
        f"  log      : {out / 'run.log'}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
