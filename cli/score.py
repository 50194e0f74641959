"""`uoht score`: one-pass-evaluation scores of result folders on UOT100 / UTB180 (or a benchmark JSON), per subset."""

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from uoht_data.errors import UohtError
from uoht_data.evaluation.benchmarks import load_benchmark
from uoht_data.evaluation.score import NORM_PRECISION_THRESHOLDS, SUCCESS_THRESHOLDS, ScoreReport, score_results


def score_command(
    benchmark: Annotated[str, typer.Option(help="uot100, utb180, or a benchmark JSON file (e.g. a synthetic "
                                                "benchmark's benchmark.json).")],
    root: Annotated[Path, typer.Option(help="Benchmark root (holding the sequence folders).")],
    results: Annotated[list[Path], typer.Option(help="Folder of <sequence>.txt results; repeat to compare several.")],
    json_out: Annotated[Path | None, typer.Option("--json", help="Write the scores as JSON here.")] = None,
    plot: Annotated[Path | None, typer.Option(help="Write success and normalised-precision curves (PNG).")] = None,
    exclude_invalid: Annotated[bool, typer.Option(help="Drop frames whose ground truth has no size, instead of "
                                                       "OSTrack's convention (they stay in).")] = False,
    skip_missing: Annotated[bool, typer.Option(help="Leave out sequences missing from the root or from any result "
                                                    "folder, instead of failing.")] = False,
    sequences: Annotated[str | None, typer.Option(help="Comma-separated sequence names (default all).")] = None,
) -> None:
    """Score each RESULTS folder against the ground truth under ROOT: AUC, precision@20px, normalised precision@0.20.

    All folders are scored on the same sequences, side by side per subset (all, similar, other, attributes).
    A missing sequence or result file, or a malformed line, is one error line naming it (exit 2).
    """
    console = Console()
    errors = Console(stderr=True, soft_wrap=True)  # one line per message, however long
    names = None if sequences is None else [n.strip() for n in sequences.split(",") if n.strip()]
    try:
        bench = load_benchmark(benchmark)
        report = score_results(bench, root, list(results), names, exclude_invalid, skip_missing)
    except UohtError as exc:
        errors.print(f"[red]error:[/] {exc}", highlight=False)
        raise typer.Exit(2) from None
    for warning in report.warnings:
        errors.print(f"[yellow]warning:[/] {warning}", highlight=False)
    if report.skipped:
        errors.print(f"[yellow]skipped {len(report.skipped)} missing sequence(s):[/] {', '.join(report.skipped)}",
                     highlight=False)
    console.print(_table(report))
    if json_out is not None:
        json_out.parent.mkdir(parents=True, exist_ok=True)
        json_out.write_text(json.dumps(report.to_json(), indent=1), encoding="utf-8")
    if plot is not None:
        _plot(report, plot)


def _table(report: ScoreReport) -> Table:
    """Subsets as rows; AUC, normalised precision and precision of each result folder side by side."""
    table = Table(title=f"{report.benchmark.name}: one-pass evaluation (%)")
    table.add_column("subset")
    table.add_column("seqs", justify="right")
    for label in report.labels:
        for metric in ("AUC", "nP@0.2", "P@20"):
            table.add_column(f"{label}\n{metric}", justify="right")
    for subset, members in report.benchmark.subsets.items():
        parts = [scores.subset(members) for scores in report.scores]
        if not parts[0].names:
            continue
        cells = []
        for part in parts:
            summary = part.summary()
            cells += [f"{summary['auc']:.2f}", f"{summary['norm_precision']:.2f}", f"{summary['precision']:.2f}"]
        table.add_row(subset, str(len(parts[0].names)), *cells)
    return table


def _plot(report: ScoreReport, path: Path) -> None:
    """Success (legend: AUC) and normalised-precision (legend: value at 0.20) curves, like UOSTrack's Fig. 15."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_success, ax_norm) = plt.subplots(1, 2, figsize=(11, 4.5))
    for label, scores in zip(report.labels, report.scores, strict=True):
        curves, summary = scores.curves(), scores.summary()
        ax_success.plot(SUCCESS_THRESHOLDS, curves["success"], label=f"{label} [{summary['auc']:.2f}]")
        ax_norm.plot(NORM_PRECISION_THRESHOLDS, curves["norm_precision"],
                     label=f"{label} [{summary['norm_precision']:.2f}]")
    for ax, title, xlabel in ((ax_success, "Success plot (AUC)", "Overlap threshold"),
                              (ax_norm, "Normalised precision plot (at 0.20)", "Normalised location error threshold")):
        ax.set_title(f"{title}: {report.benchmark.name}")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("Rate (%)")
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
        ax.legend(loc="lower left" if ax is ax_success else "lower right", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
