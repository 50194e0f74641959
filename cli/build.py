"""`uoht build-manifest`: spec -> Parquet manifest, with a progress bar per source and a summary table."""

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from uoht_data.errors import UohtError
from uoht_data.manifest.build import BuildResult, StrictBuildError, build_manifest
from uoht_data.sources import ScanOptions
from uoht_data.spec import SourceSpec, load_spec


def build_manifest_command(
    spec: Annotated[Path, typer.Argument(help="Spec TOML (see manifests/).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Manifest folder to write (replaced atomically).")],
    strict: Annotated[bool, typer.Option(help="Fail (exit 1, write nothing) on any rejected row.")] = False,
    workers: Annotated[int, typer.Option(min=1, help="Threads for image-file checks.")] = 1,
) -> None:
    """Read every source of SPEC from its official layout and write a Parquet manifest to OUT.

    Malformed rows are recorded in OUT/rejects.parquet and summarised (exit 0); with --strict any reject is
    exit 1. A spec or source that cannot be read at all is exit 2.
    """
    console = Console(stderr=True, soft_wrap=True)
    try:
        parsed = load_spec(spec)
        with Progress(TextColumn("{task.description:<14}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                      console=console, transient=False) as progress:
            result = build_manifest(parsed, out, strict=strict, workers=workers,
                                    on_source=lambda source: _scan_options(progress, source, workers))
    except StrictBuildError as exc:
        console.print(f"[red]error:[/] {exc}")
        raise typer.Exit(1) from None
    except UohtError as exc:
        console.print(f"[red]error:[/] {exc}")
        raise typer.Exit(2) from None
    _print_summary(console, result)


def _scan_options(progress: Progress, source: SourceSpec, workers: int) -> ScanOptions:
    task = progress.add_task(source.name, total=None)
    return ScanOptions(workers=workers, progress=lambda n: progress.advance(task, n),
                       set_total=lambda total: progress.update(task, total=total))


def _print_summary(console: Console, result: BuildResult) -> None:
    table = Table(title=f"manifest {result.out}")
    for column in ("source", "kind", "sequences", "frames", "visible", "rejects"):
        table.add_column(column, justify="left" if column in ("source", "kind") else "right")
    for s in result.summaries:
        table.add_row(s.name, s.kind, f"{s.sequences:,}", f"{s.frames:,}", f"{s.visible:,}", f"{s.rejects:,}")
    console.print(table)
    if result.rejects.num_rows:
        reasons = result.rejects.group_by("reason").aggregate([("reason", "count")]).sort_by(
            [("reason_count", "descending")])
        for row in reasons.slice(0, 5).to_pylist():
            console.print(f"  rejected {row['reason_count']:,} x {row['reason']}")
        console.print(f"  all rejects: {result.out / 'rejects.parquet'}")
