"""The `uoht` command line: one typer sub-command per pipeline stage, each defined in its own module."""

import typer

from uoht_cli import build, stats
from uoht_cli import score as score_cli

app = typer.Typer(
    name="uoht",
    help="Build hybrid underwater/open-air tracking manifests, sample pairs, train OSTrack and evaluate it with MBPP.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

# Explicit registration, one line per stage (no plugin discovery).
app.command("build-manifest")(build.build_manifest_command)
app.command("score")(score_cli.score_command)
app.command("stats")(stats.stats_command)


def main() -> None:
    """Console-script entry point."""
    app()
