"""The ``phenofuse`` command line."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

import phenofuse

app = typer.Typer(
    name="phenofuse",
    help="Close-range multi-sensor wheat phenotyping: from field captures to organ traits.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_show_locals=False,
)
config_app = typer.Typer(help="Inspect the configuration format.", no_args_is_help=True)
app.add_typer(config_app, name="config")
ears_app = typer.Typer(
    help="Wheat ears: detect with an ONNX YOLO-family model, evaluate against labels.",
    no_args_is_help=True,
)
app.add_typer(ears_app, name="ears")
calibrate_app = typer.Typer(
    help="Build the rig's calibration (rig.toml, DDTM, response curves) from target images.",
    no_args_is_help=True,
)
app.add_typer(calibrate_app, name="calibrate")
import_app = typer.Typer(
    help="Write a campaign folder from another instrument's files (MicaSense, ...).",
    no_args_is_help=True,
)
app.add_typer(import_app, name="import")


def _register_analysis_commands() -> None:
    """Campaign analysis sub-apps (phenofuse.agronomy)."""
    from phenofuse.agronomy.cli_model import model_app
    from phenofuse.agronomy.cli_stats import stats_app

    app.add_typer(stats_app, name="stats")
    app.add_typer(model_app, name="model")


_register_analysis_commands()

out = Console()
err = Console(stderr=True)

CampaignArg = Annotated[
    Path, typer.Argument(help="campaign.toml of the campaign", show_default=False)
]


def _models():
    from phenofuse.config import CampaignConfig, PanelConfig, RigConfig

    return {"campaign": CampaignConfig, "rig": RigConfig, "panel": PanelConfig}


FileOpt = Annotated[str, typer.Option("--file", "-f", help="Which file: campaign, rig or panel")]


def _print_problem(p) -> None:
    """One validation problem: severity, file, [key or line/column], message."""
    colour = {"error": "red", "warning": "yellow"}.get(p.severity, "blue")
    where = f" [bold]{escape('[' + p.where + ']')}[/]" if p.where else ""
    fix = f" [dim](fix: {escape(p.fix)})[/]" if getattr(p, "fix", "") else ""
    err.print(
        f"[{colour}]{p.severity}[/]: {escape(p.file)}{where}: {escape(p.message)}{fix}",
        highlight=False,
    )


@app.command()
def version() -> None:
    """Print the phenofuse version."""
    out.print(phenofuse.__version__)


@config_app.command("schema")
def config_schema(file: FileOpt = "campaign") -> None:
    """Print the JSON Schema of campaign.toml, rig.toml or panel.toml."""
    models = _models()
    if file not in models:
        err.print(f"[red]error[/]: --file must be one of {', '.join(models)}")
        raise typer.Exit(2)
    print(json.dumps(models[file].model_json_schema(), indent=2))


@config_app.command("defaults")
def config_defaults(file: FileOpt = "campaign") -> None:
    """Print every field with its default, unit and description."""
    from phenofuse.config import iter_fields

    models = _models()
    if file not in models:
        err.print(f"[red]error[/]: --file must be one of {', '.join(models)}")
        raise typer.Exit(2)
    table = Table(title=f"{file}.toml", show_lines=False)
    for col in ("key", "default", "unit", "description"):
        table.add_column(col, overflow="fold")
    for key, default, unit, desc in iter_fields(models[file]):
        if isinstance(default, str) and default.startswith("("):
            shown = default
        else:
            shown = "" if default == "" else json.dumps(default, default=str)
        table.add_row(escape(key), escape(shown), escape(unit), escape(desc))
    Console(width=160).print(table)


@app.command()
def validate(
    campaign: CampaignArg,
    images: Annotated[bool, typer.Option(help="Read image headers to check sizes")] = True,
) -> None:
    """Check a campaign (TOML, paths, manifest, images, tables); exit code 2 on errors."""
    from phenofuse.validate import validate_campaign

    report = validate_campaign(campaign, check_images=images)
    for p in sorted(report.problems, key=lambda p: (p.severity != "error", p.file)):
        _print_problem(p)
    n_e, n_w = len(report.errors), len(report.warnings)
    if n_e:
        err.print(f"[red]{n_e} error(s)[/], {n_w} warning(s)")
        raise typer.Exit(2)
    err.print(f"[green]ok[/]: no error, {n_w} warning(s)")


@app.command()
def steps() -> None:
    """List the pipeline steps in execution order."""
    from phenofuse.pipeline.steps import STEPS

    table = Table()
    for col in ("step", "sensors", "needs", "config", "outputs", "description"):
        table.add_column(col, overflow="fold")
    for s in STEPS:
        sensors = " or ".join("+".join(a) for a in s.sensors) or "-"
        table.add_row(
            s.name,
            sensors,
            ",".join(s.needs) or "-",
            s.section or "-",
            ",".join(s.outputs) or "-",
            s.description,
        )
    Console(width=160).print(table)


def _scheduler_value(value: str | None) -> str | None:
    """``--scheduler``: a usage error (exit status 2) unless tcp://HOST:PORT, local:N or a
    scheduler file."""
    if value is None:
        return None
    from phenofuse.pipeline.executors import SchedulerError, parse_scheduler

    try:
        parse_scheduler(value)
    except SchedulerError as exc:
        raise typer.BadParameter(str(exc).removeprefix("--scheduler ")) from exc
    return value


@app.command()
def run(
    campaign: CampaignArg,
    workers: Annotated[
        int | None, typer.Option("--workers", "-j", help="Local worker processes [default: cores]")
    ] = None,
    scheduler: Annotated[
        str | None,
        typer.Option(
            help="Run on Dask: tcp://HOST:PORT (a running `dask scheduler`; start workers with "
            "`dask worker tcp://HOST:PORT --nthreads 1 --resources capture=1`), local:N (N "
            "worker processes on this machine) or a scheduler file (.json); see "
            "docs/cluster.md",
            callback=_scheduler_value,
        ),
    ] = None,
    only: Annotated[
        list[str] | None, typer.Option("--only", help="Only (re)compute this step (repeatable)")
    ] = None,
    force: Annotated[bool, typer.Option(help="Recompute cached results")] = False,
    strict: Annotated[
        bool, typer.Option("--strict", help="Validation warnings stop the run as errors do")
    ] = False,
    keep_failures: Annotated[
        bool,
        typer.Option(
            "--keep-failures",
            help="Reuse cached failures of steps whose inputs did not change (by default a "
            "failed step is computed again)",
        ),
    ] = False,
    report: Annotated[bool, typer.Option(help="Write results/report/index.html")] = True,
    analyse: Annotated[
        bool,
        typer.Option(help="Run the campaign analysis after the captures (phenofuse analyse)"),
    ] = True,
    progress: Annotated[bool | None, typer.Option(help="Show the progress bar")] = None,
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Debug logging")] = False,
) -> None:
    """Run the pipeline on a campaign and write results/ (DuckDB, traits, rasters, log).

    Exit status: 0 every capture succeeded; 1 some capture failed or was partial, or a
    manifest row was rejected (results of the others are written); 2 the campaign is invalid
    (nothing was run; with --strict, warnings count), or the --scheduler cannot be reached; 3
    another run or analysis of the same campaign is in progress (nothing was run; the message
    names its process); 4 the Dask scheduler was lost during the run (finished captures are
    kept: rerun the same command to resume).
    """
    from phenofuse.pipeline.executors import SchedulerError
    from phenofuse.pipeline.exit_codes import EXIT_INVALID, EXIT_LOCKED
    from phenofuse.pipeline.lock import CampaignLocked
    from phenofuse.pipeline.runner import CampaignInvalid, run_campaign

    logging.basicConfig(level=logging.DEBUG if verbose else logging.WARNING)
    try:
        summary = run_campaign(
            campaign,
            workers=workers,
            scheduler=scheduler,
            only=only,
            force=force,
            progress=progress,
            console=err,
            report=report,
            analyse=analyse,
            strict=strict,
            keep_failures=keep_failures,
        )
    except CampaignInvalid as exc:
        for p in exc.report.problems:
            _print_problem(p)
        more = " (--strict: warnings count)" if strict else ""
        err.print(f"fix these problems (see 'phenofuse validate') and run again{more}")
        raise typer.Exit(EXIT_INVALID) from exc
    except CampaignLocked as exc:
        err.print(f"[red]error[/]: {escape(str(exc))}", highlight=False)
        raise typer.Exit(EXIT_LOCKED) from exc
    except KeyError as exc:
        err.print(f"[red]error[/]: {exc.args[0]}")
        raise typer.Exit(EXIT_INVALID) from exc
    except SchedulerError as exc:  # unreachable (2) or lost during the run (4)
        err.print(f"[red]error[/]: {escape(str(exc))}", highlight=False)
        raise typer.Exit(exc.exit_code) from exc
    c = summary.status_counts
    err.print(
        f"{summary.n_captures} captures: {c.get('ok', 0)} ok, {c.get('partial', 0)} partial, "
        f"{c.get('failed', 0)} failed, {c.get('nothing_to_do', 0)} with nothing to do; "
        f"steps computed {summary.step_counts.get('computed', 0)}, "
        f"cached {summary.step_counts.get('cached', 0)} ({summary.duration_s:.1f} s)"
    )
    o = summary.output_dir
    err.print(
        f"results: {o / 'results.duckdb'}\ntraits:  {o / 'traits.parquet'}, "
        f"{o / 'traits.csv'}\nrasters: {o / 'captures'}\nlog:     {o / 'run.log'}"
    )
    if summary.exit_code:
        n_rows = (
            f", {summary.rejected_rows} manifest row(s) rejected" if summary.rejected_rows else ""
        )
        err.print(
            f"[red]{len(summary.failed)} capture(s) failed or partial{n_rows}[/]: see the qc "
            f"table and {o / 'run.log'}"
        )
        raise typer.Exit(summary.exit_code)


@app.command()
def analyse(
    campaign: CampaignArg,
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Log each note")] = False,
) -> None:
    """Campaign analysis after 'phenofuse run': thermal time, season curves, letters, models.

    Writes the tables into results/results.duckdb (analysis_<name>) and results/analysis/
    (CSV), the models into results/models/ (JSON); prints what could not be analysed and why.
    Exit status 2 when an input table is unusable (the message names file, row and fix); 3
    when a run or another analysis of the campaign is in progress (nothing was written).
    """
    from phenofuse.agronomy.campaign import AnalysisInputError, analyse_campaign
    from phenofuse.config import CampaignConfig
    from phenofuse.pipeline.exit_codes import EXIT_LOCKED
    from phenofuse.pipeline.lock import CampaignLocked, lock_if_present

    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING)
    folder = CampaignConfig.load(campaign).output_dir
    try:
        # held while it reads too: a run in progress would change the tables under it
        with lock_if_present(folder, "analyse"):
            result = analyse_campaign(campaign)
    except AnalysisInputError as exc:
        err.print(f"[red]error[/]: {escape(str(exc))}", highlight=False)
        raise typer.Exit(2) from exc
    except CampaignLocked as exc:
        err.print(f"[red]error[/]: {escape(str(exc))}", highlight=False)
        raise typer.Exit(EXIT_LOCKED) from exc
    for name, table in result.tables.items():
        out.print(f"{name:>14}: {len(table)} rows")
    for target in result.models:
        out.print(f"{'model':>14}: {folder / 'models' / (target + '.json')}")
    if len(result.notes):
        err.print(f"not analysed ({len(result.notes)}):")
        for n in result.notes.itertuples(index=False):
            err.print(f"  {n.analysis} {escape(n.subject)}: {escape(n.reason)}", highlight=False)
    out.print(f"tables: {folder / 'analysis'} and {folder / 'results.duckdb'}")


@app.command()
def export(
    campaign: CampaignArg,
    format: Annotated[
        str,
        typer.Option(
            "--format",
            help="miappe-isa (ISA-Tab with the trait definition file), brapi (BrAPI v2.1 "
            "JSON) or wide (one table per level and a data dictionary)",
        ),
    ] = "wide",
    out_dir: Annotated[
        Path | None,
        typer.Option("--out", help="Folder to write (default: <output>/export/<format>)"),
    ] = None,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace an existing export in that folder")
    ] = False,
) -> None:
    """Export the results for others: MIAPPE ISA-Tab, BrAPI v2.1 JSON or wide tables.

    Run after 'phenofuse run'; the analysis tables it (or 'phenofuse analyse') wrote are
    exported too: thermal time, season summaries, predictions, letters. Every export records
    the software version, the configuration hash and the run id (provenance.json). Exit
    status 2 when the campaign cannot be exported or the folder already holds an export
    (see --overwrite); 3 when a run or an analysis of the campaign is in progress.
    """
    from phenofuse.config import CampaignConfig
    from phenofuse.export import FORMATS, ExportExistsError, ExportInputError, export_campaign
    from phenofuse.pipeline.exit_codes import EXIT_LOCKED
    from phenofuse.pipeline.lock import CampaignLocked, lock_if_present

    if format not in FORMATS:
        err.print(f"[red]error[/]: --format {escape(format)}: use one of {', '.join(FORMATS)}")
        raise typer.Exit(2)
    try:
        # a run holds results.duckdb open for writing: wait for it rather than read half
        with lock_if_present(CampaignConfig.load(campaign).output_dir, "export"):
            result = export_campaign(campaign, format, out_dir, overwrite=overwrite)
    except (ExportInputError, ExportExistsError) as exc:
        err.print(f"[red]error[/]: {escape(str(exc))}", highlight=False)
        raise typer.Exit(2) from exc
    except CampaignLocked as exc:
        err.print(f"[red]error[/]: {escape(str(exc))}", highlight=False)
        raise typer.Exit(EXIT_LOCKED) from exc
    if result.missing:
        err.print(
            f"[yellow]warning[/]: {campaign}: {len(result.missing)} mandatory MIAPPE field(s) "
            "missing, set them in campaign.toml: " + escape("; ".join(map(str, result.missing))),
            highlight=False,
        )
    for note in result.notes:
        err.print(f"note: {escape(note)}", highlight=False)
    out.print(
        f"{format}: {result.n_variables} variables, {result.n_observations} values, "
        f"{len(result.files)} files in {result.folder}",
        highlight=False,
    )


ModelOpt = Annotated[
    Path | None,
    typer.Option("--model", help="ONNX model (YOLOv5/v8/11 export) [default: the bundled model]"),
]


TilingOpt = Annotated[
    str,
    typer.Option(
        help="auto (tiles chosen from the image size and --gsd-mm so that ears reach the "
        "detector at its training scale), grid (thesis 2 x 2), overlap or none"
    ),
]
GsdOpt = Annotated[
    float | None,
    typer.Option(
        "--gsd-mm",
        help="Ground sampling at the ear layer, mm per image pixel (2 d tan(HFOV/2) / width "
        "at distance d), for --tiling auto; default: the image's pixels are taken to be at "
        "the training scale (as GWHD's are)",
        min=0.001,
    ),
]


def _ear_detector(model: Path | None, tiling: str, gsd_mm: float | None = None):
    from pydantic import ValidationError

    from phenofuse.ears import EarModelError, EarParams, make_detector

    try:
        params = EarParams(
            tiling=tiling,
            tiling_ground_sampling_mm=gsd_mm,
            **({"model_path": str(model)} if model else {}),
        )
    except ValidationError as exc:
        err.print(f"[red]error[/]: --tiling {escape(tiling)}: auto, grid, overlap or none")
        raise typer.Exit(2) from exc
    try:
        return params, make_detector(params)
    except EarModelError as exc:
        err.print(f"[red]error[/]: {escape(str(exc))}", highlight=False)
        raise typer.Exit(2) from exc


def _tiling_warnings(warnings) -> None:
    """Print each distinct mis-scaled tiling warning once."""
    for w in dict.fromkeys(warnings):
        err.print(f"[yellow]warning[/]: {escape(w)}", highlight=False)


@ears_app.command("detect")
def ears_detect(
    images: Annotated[list[Path], typer.Argument(help="Image files (TIFF, PNG, JPEG)")],
    out: Annotated[Path, typer.Option("--out", help="Folder for <image stem>.json")],
    model: ModelOpt = None,
    tiling: TilingOpt = "auto",
    gsd_mm: GsdOpt = None,
) -> None:
    """Detect ears; write {"boxes": [[x0, y0, x1, y1, score], ...], "count": N, "tiling":
    {...}} per image."""
    from phenofuse.ears import EarImageError, detect_images
    from phenofuse.io.images import write_json

    params, detector = _ear_detector(model, tiling, gsd_mm)
    try:
        results = detect_images(images, detector, params)
    except EarImageError as exc:
        err.print(f"[red]error[/]: {escape(str(exc))}", highlight=False)
        raise typer.Exit(2) from exc
    _tiling_warnings(r["tiling"]["warning"] for r in results.values() if r["tiling"]["warning"])
    for path, result in results.items():
        write_json(out / f"{Path(path).stem}.json", result)
    err.print(f"{len(results)} image(s): {sum(r['count'] for r in results.values())} ears -> {out}")


@ears_app.command("evaluate")
def ears_evaluate(
    images: Annotated[Path, typer.Option("--images", help="Folder of labelled images")],
    labels: Annotated[Path, typer.Option("--labels", help="Label file or folder")],
    format: Annotated[str, typer.Option("--format", help="gwhd, yolo or coco")] = "gwhd",
    model: ModelOpt = None,
    tiling: TilingOpt = "auto",
    gsd_mm: GsdOpt = None,
) -> None:
    """Detection metrics (TP/FP/FN at IoU 0.5, P, R, F1, AP@0.5, mAP@0.5:0.75) as JSON."""
    from phenofuse.ears import evaluate_folder

    params, detector = _ear_detector(model, tiling, gsd_mm)
    res = evaluate_folder(images, labels, format, detector, params)
    _tiling_warnings(res["warnings"])
    print(json.dumps(res, indent=2))


def _print_import_report(report, source: str) -> None:
    """What an importer wrote, skipped and could not fill in from ``source``, its
    validation problems and the verdict."""
    for path in report.written:
        out.print(f"wrote {escape(path)}", highlight=False)
    for line in report.skipped:
        err.print(f"[yellow]skipped[/]: {escape(line)}", highlight=False)
    if report.missing:
        out.print(f"not filled in from {source}:", highlight=False)
        for line in report.missing:
            out.print(f"  - {escape(line)}", highlight=False)
    for p in sorted(report.problems, key=lambda p: (p.severity != "error", p.file)):
        _print_problem(p)
    errors = sum(p.severity == "error" for p in report.problems)
    verdict = f"[red]{errors} validation error(s)[/]" if errors else "[green]valid[/]"
    err.print(f"{verdict}: run 'phenofuse run {escape(str(report.campaign))}'")


@import_app.command("micasense")
def import_micasense_cmd(
    src_dir: Annotated[
        Path, typer.Argument(help="Folder of MicaSense IMG_NNNN_B.tif files (searched recursively)")
    ],
    out_dir: Annotated[Path, typer.Option("--out", help="Campaign folder to write")],
    panel_reflectance: Annotated[
        str | None,
        typer.Option(
            "--panel-reflectance",
            help="Panel reflectance per band centre, NM=R,...: e.g. "
            "475=0.67,560=0.69,668=0.68,840=0.61,717=0.67 (the panel's calibration sheet)",
        ),
    ] = None,
    dls_ils: Annotated[
        str,
        typer.Option(
            "--dls-ils",
            help="auto | always | never: which captures reference their DLS record "
            "(ils/<capture>.csv) in captures.csv; auto = the canopy captures without a panel "
            "capture of their date",
        ),
    ] = "auto",
    copy: Annotated[bool, typer.Option(help="Copy the images into the campaign folder")] = False,
    force: Annotated[bool, typer.Option(help="Overwrite an existing campaign.toml")] = False,
) -> None:
    """Write campaign.toml, rig.toml (camera model from the metadata), captures.csv (exposure,
    gain, panel captures found by their QR code), panel.toml, plots.csv; list what could not
    be filled in. Exit status 2 when nothing could be imported."""
    from phenofuse.io.importers import ImportError_, import_micasense, parse_panel_reflectance

    try:
        rho = parse_panel_reflectance(panel_reflectance) if panel_reflectance else None
        report = import_micasense(
            src_dir, out_dir, rho, copy_images=copy, overwrite=force, dls_ils=dls_ils
        )
    except (ImportError_, ValueError) as exc:
        err.print(f"[red]error[/]: {escape(str(exc))}", highlight=False)
        raise typer.Exit(2) from exc
    n_panel = len(report.panel_captures)
    serials = ", ".join(sorted(set(report.panel_captures.values()))) or "none"
    out.print(
        f"{len(report.captures)} captures ({n_panel} panel: {serials}); cameras "
        f"{', '.join(report.sensors)}, master {report.master}",
        highlight=False,
    )
    _print_import_report(report, "the metadata")


@import_app.command("folder")
def import_folder_cmd(
    src_dir: Annotated[Path, typer.Argument(help="Folder of images named by the pattern")],
    out_dir: Annotated[Path, typer.Option("--out", help="Campaign folder to write")],
    pattern: Annotated[
        list[str],
        typer.Option(
            "--pattern",
            help="File-name pattern, e.g. '{plot_id}_{time:%Y%m%d_%H%M%S}_{capture_id}_"
            "{sensor}.tif'; fields capture_id and sensor (required), plot_id, time (with its "
            "strftime format), kind (canopy|panel), {_x} to ignore a part; a '/' matches "
            "sub-folders; repeat it: the first pattern that matches a file wins",
        ),
    ],
    rig: Annotated[
        Path | None,
        typer.Option("--rig", help="Your rig.toml (default: write a minimal one)"),
    ] = None,
    plots: Annotated[
        Path | None,
        typer.Option("--plots", help="Your plots.csv (default: one plot per {plot_id})"),
    ] = None,
    panel: Annotated[
        Path | None, typer.Option("--panel", help="Your panel.toml (the panel captures' reference)")
    ] = None,
    sensor_map: Annotated[
        str | None,
        typer.Option(
            "--sensor-map",
            help="Sensor part of the names = rig camera, e.g. RGB=rgb_left,NIR=ms800",
        ),
    ] = None,
    time_from: Annotated[
        str,
        typer.Option(
            "--time-from",
            help="auto | name | exif | mtime: the {time} field, EXIF DateTimeOriginal, the "
            "file's modification time (auto: name, else EXIF, else mtime)",
        ),
    ] = "auto",
    timezone: Annotated[
        str,
        typer.Option("--timezone", help="IANA time zone of the site, e.g. Europe/Brussels"),
    ] = "UTC",
    site: Annotated[
        str | None,
        typer.Option("--site", help="LAT,LON[,ELEVATION_M] of the site (default: the GPS)"),
    ] = None,
    copy: Annotated[bool, typer.Option(help="Copy the images into the campaign folder")] = False,
    force: Annotated[bool, typer.Option(help="Overwrite an existing campaign.toml")] = False,
) -> None:
    """Write campaign.toml, captures.csv, plots.csv and (without --rig) a minimal rig.toml
    for a plain folder of images named by a pattern; list the files no pattern matches and
    what could not be filled in. Exit status 2 when nothing could be imported."""
    from phenofuse.io.folder_import import import_folder, parse_sensor_map
    from phenofuse.io.importers import ImportError_

    try:
        mapping = parse_sensor_map(sensor_map) if sensor_map else None
        coords = [float(x) for x in site.split(",")] if site else None
        if coords is not None and len(coords) not in (2, 3):
            raise ValueError(f"--site {site!r}: expected LAT,LON or LAT,LON,ELEVATION_M")
        report = import_folder(
            src_dir,
            out_dir,
            pattern,
            rig=rig,
            plots=plots,
            panel=panel,
            sensor_map=mapping,
            time_from=time_from,  # type: ignore[arg-type]
            timezone=timezone,
            site=coords,
            copy_images=copy,
            overwrite=force,
        )
    except (ImportError_, ValueError) as exc:
        err.print(f"[red]error[/]: {escape(str(exc))}", highlight=False)
        raise typer.Exit(2) from exc
    n_panel = len(report.panel_captures)
    out.print(
        f"{len(report.captures)} captures ({n_panel} panel); cameras "
        f"{', '.join(report.sensors)}" + (f", master {report.master}" if report.master else ""),
        highlight=False,
    )
    for line in report.examples:
        out.print(f"read {escape(line)}", highlight=False)
    _print_import_report(report, "the files")


def _register_stage_commands() -> None:
    """Commands whose implementation lives with their stage."""
    from phenofuse.agronomy.cli_lai import lai
    from phenofuse.calibrate.cli_all import calibrate_all_command
    from phenofuse.calibrate.cli_ddtm import ddtm
    from phenofuse.calibrate.cli_poses import poses
    from phenofuse.calibrate.cli_response import response
    from phenofuse.calibrate.cli_stereo import intrinsics, stereo
    from phenofuse.calibrate.white_balance import white_balance
    from phenofuse.ears.train.cli import simdata, train
    from phenofuse.report.cli import report
    from phenofuse.simulate.cli import simulate

    app.command("simulate")(simulate)
    app.command("report")(report)
    app.command("lai")(lai)
    calibrate_app.command("ddtm")(ddtm)
    calibrate_app.command("response")(response)
    calibrate_app.command("intrinsics")(intrinsics)
    calibrate_app.command("stereo")(stereo)
    calibrate_app.command("poses")(poses)
    calibrate_app.command("white-balance")(white_balance)
    calibrate_app.command("all")(calibrate_all_command)
    ears_app.command("simdata")(simdata)
    ears_app.command("train")(train)


_register_stage_commands()


def main() -> None:  # pragma: no cover - console entry point
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
