"""`uoht stats`: a manifest's per-source counts and, with --balance, the expected sampling balance of an epoch."""

import json
from pathlib import Path
from typing import Annotated

import typer
from rich import box
from rich.console import Console
from rich.table import Table

from uoht_data.balance import Recipe, balance_report, parse_weights, plot_balance, recipe_for
from uoht_data.errors import UohtError
from uoht_data.manifest.load import load_manifest
from uoht_data.sampling import GROUP_COLUMNS


def stats_command(
    manifest: Annotated[Path, typer.Argument(help="Manifest folder written by `uoht build-manifest`.")],
    balance: Annotated[bool, typer.Option("--balance", help="Report the expected share of draws per source, "
                                          "domain and class (implied by --json, --plot, --compare).")] = False,
    weights: Annotated[str | None, typer.Option(help="Override weights by name, e.g. lasot=1,ruod=2 "
                                                "(0 drops a source).")] = None,
    group_by: Annotated[str, typer.Option(help="Draw a source, a domain or a class first.")] = "source",
    json_path: Annotated[Path | None, typer.Option("--json", help="Write the report as JSON.")] = None,
    plot: Annotated[Path | None, typer.Option(help="Write a PNG of each source's share of an epoch.")] = None,
    compare: Annotated[str | None, typer.Option(help="A second recipe to set beside this one: another manifest "
                                                "folder, a spec TOML (re-weights this manifest) or NAME=W,...")] = None,
    top: Annotated[int, typer.Option(min=1, help="Classes listed per domain.")] = 5,
) -> None:
    """Print MANIFEST's sources and, with --balance, what share of an epoch each source, domain and class gets.

    Exit code 2 with one line for an unreadable manifest, a malformed --weights or an unknown source name.
    """
    console = Console()
    try:
        if group_by not in GROUP_COLUMNS:
            raise UohtError(f"--group-by {group_by!r}; allowed: {', '.join(GROUP_COLUMNS)}")
        parsed = load_manifest(manifest)
        override = parse_weights(weights) if weights is not None else None
        report = balance_report(parsed, override, group_by=group_by, top=top)  # type: ignore[arg-type]
        other = recipe_for(parsed, compare, group_by, top=top) if compare else None  # type: ignore[arg-type]
        balance = balance or any(x is not None for x in (json_path, plot, compare))
        _print_sources(console, report, balance)
        if balance:
            _print_balance(console, report)
            if other is not None:
                _print_comparison(console, report, other)
        if json_path is not None:
            payload = dict(report)
            if other is not None:
                payload["compare"] = {"label": other.label, "notes": list(other.notes), **other.report}
            json_path.write_text(json.dumps(payload, indent=2) + "\n", encoding="utf-8")
        if plot is not None:
            recipes = [Recipe(parsed.name if weights is None else f"{parsed.name} ({weights})", report)]
            plot_balance(recipes + ([other] if other else []), plot)
    except (UohtError, OSError) as exc:
        Console(stderr=True).print(f"[red]error:[/] {exc}", soft_wrap=True, highlight=False)
        raise typer.Exit(2) from None


def _pct(share: float) -> str:
    return f"{100 * share:.2f} %"


def _print_sources(console: Console, report: dict, balance: bool) -> None:
    title = f"sources of {report['summary']['name']} ({report['summary']['manifest']})"
    table = Table(title=title, caption="uw = underwater", box=box.SIMPLE_HEAD)
    for column in ("source", "seqs", "eligible", "frames", "visible", "classes", "uw seqs"):
        table.add_column(column, justify="left" if column == "source" else "right")
    for name, s in report["sources"].items():
        table.add_row(name, f"{s['sequences']:,}", f"{s['eligible']:,}", f"{s['frames']:,}",
                      f"{s['visible_frames']:,}", f"{s['classes']:,}", f"{s['underwater_sequences']:,}")
    console.print(table)
    if not balance:
        return
    draws = Table(title="draws per source (expected per epoch)", box=box.SIMPLE_HEAD)
    for column in ("source", "weight", "share of draws", "underwater of its draws"):
        draws.add_column(column, justify="left" if column == "source" else "right")
    for name, s in report["sources"].items():
        draws.add_row(name, "-" if s["weight"] is None else f"{s['weight']:g}", _pct(s["sample_share"]),
                      _pct(s["underwater_share"]))
    console.print(draws)


def _print_balance(console: Console, report: dict) -> None:
    summary = report["summary"]
    domains = Table(title=f"domains (groups drawn first: {summary['group_by']})")
    for column in ("domain", "sequences", "eligible", "frames", "share of draws"):
        domains.add_column(column, justify="left" if column == "domain" else "right")
    for name, d in report["domains"].items():
        domains.add_row(name, f"{d['sequences']:,}", f"{d['eligible']:,}", f"{d['frames']:,}",
                        _pct(d["sample_share"]))
    console.print(domains)
    console.print(f"[bold]{summary['headline']}[/]")
    classes = Table(title="class balance per domain")
    for column in ("domain", "classes", "effective classes", "max/min share", "top classes (share of draws)"):
        classes.add_column(column, justify="left" if column in ("domain", "top classes (share of draws)") else "right")
    for name, c in report["classes"].items():
        ratio = "-" if c["max_min_ratio"] is None else f"{c['max_min_ratio']:.1f} x"
        top = ", ".join(f"{t['class']} {_pct(t['share'])}" for t in c["top"])
        classes.add_row(name, f"{c['classes']:,}", f"{c['effective_classes']:.1f}", ratio, top)
    console.print(classes)


def _print_comparison(console: Console, report: dict, other: Recipe) -> None:
    """Share of draws per source under this recipe and the --compare one, side by side."""
    table = Table(title=f"this recipe vs {other.label}")
    for column in ("source", "share (this)", "underwater of it (this)", "share (compare)",
                   "underwater of it (compare)"):
        table.add_column(column, justify="left" if column == "source" else "right")
    names = dict.fromkeys([*report["sources"], *other.report["sources"]])
    for name in names:
        cells = [name]
        for sources in (report["sources"], other.report["sources"]):
            s = sources.get(name)
            cells += ["-", "-"] if s is None else [_pct(s["sample_share"]), _pct(s["underwater_share"])]
        table.add_row(*cells)
    console.print(table)
    for note in other.notes:
        console.print(f"note: {note}")
    console.print(f"this:    {report['summary']['headline']}")
    console.print(f"compare: {other.report['summary']['headline']}")
