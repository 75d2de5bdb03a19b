"""``make demo``: simulate a small trial, run the whole pipeline, say where things are."""

from __future__ import annotations

import shutil
import sys
import time
from pathlib import Path

from rich.console import Console

from phenofuse.pipeline.exit_codes import EXIT_LOCKED
from phenofuse.pipeline.lock import CampaignLocked, lock_if_present
from phenofuse.pipeline.runner import run_campaign
from phenofuse.simulate import simulate_campaign


def main(argv: list[str] | None = None) -> int:
    """Simulate the ``small`` preset (RGB pair at half size) into the given folder (default
    ``demo``) and run it."""
    argv = sys.argv[1:] if argv is None else argv
    folder = Path(argv[0] if argv else "demo").resolve()
    console = Console(stderr=True)
    try:  # never delete the folder of a demo still running
        with lock_if_present(folder / "results", "demo"):
            if folder.exists():
                shutil.rmtree(folder)
    except CampaignLocked as exc:
        console.print(f"[red]error[/]: {exc}", highlight=False)
        return EXIT_LOCKED
    console.print(f"simulating a small trial (2 plots x 2 dates x 2 captures) into {folder} ...")
    t0 = time.perf_counter()
    # RGB at half size (1280 x 1024): the ear detector needs <= 1 mm per pixel, the quarter
    # size of the other cameras samples 1.8 mm (docs/models/ears.md)
    campaign = simulate_campaign(folder, preset="small", seed=0, sensor__rgb_resolution_scale=0.5)
    console.print(f"simulated in {time.perf_counter() - t0:.0f} s; running the pipeline")
    try:
        summary = run_campaign(campaign, console=console)
    except CampaignLocked as exc:  # another demo started on the same folder meanwhile
        console.print(f"[red]error[/]: {exc}", highlight=False)
        return EXIT_LOCKED
    out = summary.output_dir
    console.print(
        f"\n[bold]done[/]: {summary.n_captures} captures in {summary.duration_s:.1f} s\n"
        f"  report   : {out / 'report' / 'index.html'}\n"
        f"  traits   : {out / 'traits.parquet'}  {out / 'traits.csv'}\n"
        f"  per plot : {out / 'plots.parquet'}\n"
        f"  database : {out / 'results.duckdb'}\n"
        f"  rasters  : {out / 'captures'}\n"
        f"  log      : {out / 'run.log'}\n"
        f"  truth    : {folder / 'truth'} (the simulator's ground truth)\n"
        f"  export   : phenofuse export {campaign} --format miappe-isa|brapi|wide",
        highlight=False,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
