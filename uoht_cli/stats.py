"""`uoht stats`: a manifest's per-source counts and, with --balance, the expected sampling balance of an epoch."""

import json
from pathlib import Path
from typing import Annotated

import typer
from rich import box

from uoht_cli.output import Output, exit_codes, out_file, output, table
from uoht_data.balance import Recipe, balance_report, parse_weights, plot_balance, recipe_for
from uoht_data.errors import UohtError
from uoht_data.manifest.load import load_manifest
from uoht_data.sampling import GROUP_COLUMNS


def stats_command(
    manifest: Annotated[Path, typer.Argument(help="Manifest folder written by `uoht build-manifest`.")],
    balance: Annotated[bool, typer.Option("--balance", help="Report the expected share of draws per source, "
                                          "domain and class (implied by every option below).")] = False,
    weights: Annotated[str | None, typer.Option(help="Override weights by name, e.g. lasot=1,ruod=2 "
                                                "(0 drops a source).")] = None,
    group_by: Annotated[str | None, typer.Option(help="Draw a source, a domain or a class first "
                                                      "(default: source).")] = None,
    json_path: Annotated[Path | None, typer.Option("--json", help="Write the report as JSON.")] = None,
    plot: Annotated[Path | None, typer.Option(help="Write a PNG of each source's share of an epoch.")] = None,
    compare: Annotated[str | None, typer.Option(help="A second recipe to set beside this one: another manifest "
                                                "folder, a spec TOML (re-weights this manifest) or NAME=W,...")] = None,
    top: Annotated[int, typer.Option(min=1, help="Classes listed per domain.")] = 5,
) -> None:
    """Print MANIFEST's sources and, with --balance, what share of an epoch each source, domain and class gets.

    --weights, --group-by, --compare, --json and --plot all imply --balance. Exit code 2 with one line for an
    unreadable manifest, a malformed --weights, an unknown source name or a missing --compare recipe.
    """
    console = output()
    with exit_codes(console):
        if group_by is not None and group_by not in GROUP_COLUMNS:
            raise UohtError(f"--group-by {group_by!r}; allowed: {', '.join(GROUP_COLUMNS)}")
        if json_path is not None:
            out_file(json_path, (".json",), "--json")
        if plot is not None:
            out_file(plot, (".png",), "--plot")
        parsed = load_manifest(manifest)
        grouping = group_by or "source"
        override = parse_weights(weights) if weights is not None else None
        report = balance_report(parsed, override, group_by=grouping, top=top)  # type: ignore[arg-type]
        other = recipe_for(parsed, compare, grouping, top=top) if compare else None  # type: ignore[arg-type]
        balance = balance or any(x is not None for x in (weights, group_by, json_path, plot, compare))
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
            console.wrote(json_path, "balance report (JSON)")
        if plot is not None:
            recipes = [Recipe(parsed.name if weights is None else f"{parsed.name} ({weights})", report)]
            plot_balance(recipes + ([other] if other else []), plot)
            console.wrote(plot, "balance plot (PNG)")


def _pct(share: float) -> str:
    return f"{100 * share:.2f} %"


def _print_sources(console: Output, report: dict, balance: bool) -> None:
    title = f"sources of {report['summary']['name']} ({report['summary']['manifest']})"
    grid = table(title, ("source", "seqs", "eligible", "frames", "visible", "classes", "uw seqs"), ("source",),
                 caption="uw = underwater", box=box.SIMPLE_HEAD)
    for name, s in report["sources"].items():
        classes = "unlabelled" if s["classes"] == 0 and s["unlabelled_sequences"] else f"{s['classes']:,}"
        grid.add_row(name, f"{s['sequences']:,}", f"{s['eligible']:,}", f"{s['frames']:,}",
                     f"{s['visible_frames']:,}", classes, f"{s['underwater_sequences']:,}")
    console.show(grid)
    if not balance:
        return
    draws = table("draws per source (expected per epoch)", ("source", "weight", "share of draws",
                                                             "underwater of its draws"), ("source",),
                  box=box.SIMPLE_HEAD)
    for name, s in report["sources"].items():
        draws.add_row(name, "-" if s["weight"] is None else f"{s['weight']:g}", _pct(s["sample_share"]),
                      _pct(s["underwater_share"]))
    console.show(draws)


def _print_balance(console: Output, report: dict) -> None:
    summary = report["summary"]
    domains = table(f"domains (groups drawn first: {summary['group_by']})",
                    ("domain", "sequences", "eligible", "frames", "share of draws"), ("domain",))
    for name, d in report["domains"].items():
        domains.add_row(name, f"{d['sequences']:,}", f"{d['eligible']:,}", f"{d['frames']:,}",
                        _pct(d["sample_share"]))
    console.show(domains)
    console.result(summary["headline"], style="bold")
    top_column = "top classes (share of draws)"
    classes = table("class balance per domain (unlabelled sources are not a class)",
                    ("domain", "classes", "effective classes", "max/min share", top_column, "unlabelled"),
                    ("domain", top_column), wrap=(top_column,))
    for name, c in report["classes"].items():
        ratio = "-" if c["max_min_ratio"] is None else f"{c['max_min_ratio']:.1f} x"
        top = ", ".join(f"{t['class']} {_pct(t['share'])}" for t in c["top"])
        classes.add_row(name, f"{c['classes']:,}", f"{c['effective_classes']:.1f}", ratio, top,
                        _pct(c["unlabelled_share"]))
    console.show(classes)


def _print_comparison(console: Output, report: dict, other: Recipe) -> None:
    """Share of draws per source under this recipe and the --compare one, side by side."""
    grid = table(f"this recipe vs {other.label}", ("source", "share (this)", "underwater of it (this)",
                                                    "share (compare)", "underwater of it (compare)"), ("source",))
    names = dict.fromkeys([*report["sources"], *other.report["sources"]])
    for name in names:
        cells = [name]
        for sources in (report["sources"], other.report["sources"]):
            s = sources.get(name)
            cells += ["-", "-"] if s is None else [_pct(s["sample_share"]), _pct(s["underwater_share"])]
        grid.add_row(*cells)
    console.show(grid)
    for note in other.notes:
        console.result(f"note: {note}")
    console.result(f"this:    {report['summary']['headline']}")
    console.result(f"compare: {other.report['summary']['headline']}")
