"""The `uoht` command line: one typer sub-command per pipeline stage, each defined in its own module."""

import sys
from collections.abc import Callable, Sequence
from typing import Annotated, Any

import typer
from typer.core import TyperGroup

from uoht_cli import build, demo, stats
from uoht_cli import eval as eval_cli
from uoht_cli import export as export_cli
from uoht_cli import pack as pack_cli
from uoht_cli import preview as preview_cli
from uoht_cli import report as report_cli
from uoht_cli import score as score_cli
from uoht_cli import store as store_cli
from uoht_cli import track as track_cli
from uoht_cli import train as train_cli
from uoht_cli import view as view_cli
from uoht_cli.output import EXIT_BAD_INPUT, EXIT_INTERRUPTED, exit_codes, output
from uoht_data import __version__


class _Interrupted(BaseException):
    """Ctrl-C inside typer's argument parsing or a command's call: typer would turn a KeyboardInterrupt there into a
    silent exit 130 (before the command's `exit_codes` guard is entered, nothing says why); this passes through it."""


class _Group(TyperGroup):
    """uoht's command group: a usage error (a missing argument, an unknown option, a value out of range) is one
    `error:` line on stderr and exit 2, as every other bad input, instead of the usage, a hint and the message."""

    def main(self, args: Sequence[str] | None = None, prog_name: str | None = None, complete_var: str | None = None,
             standalone_mode: bool = True, **extra: Any) -> Any:
        if not standalone_mode:  # called from code (`uoht demo`): exceptions and exit codes go to the caller
            try:
                return super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
            except _Interrupted:
                raise KeyboardInterrupt from None
        if not (sys.argv[1:] if args is None else args):
            return super().main(args, prog_name, complete_var, **extra)  # no arguments: the help (no_args_is_help)
        console = output()
        try:
            try:
                code = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
            except typer.Abort:
                console.fail("aborted", EXIT_BAD_INPUT)
            except _Interrupted:
                console.fail("interrupted", EXIT_INTERRUPTED)
            except typer.TyperException as exc:  # click's ClickException, UsageError, BadParameter ...
                context = getattr(exc, "ctx", None)
                hint = f" (see {context.command_path} --help)" if context is not None else ""
                console.fail(exc.format_message().rstrip(".") + hint, getattr(exc, "exit_code", EXIT_BAD_INPUT))
        except typer.Exit as stop:
            code = stop.exit_code
        sys.exit(code if isinstance(code, int) else 0)

    def make_context(self, *args: Any, **kwargs: Any) -> Any:
        try:
            return super().make_context(*args, **kwargs)
        except KeyboardInterrupt:
            raise _Interrupted from None

    def invoke(self, ctx: Any) -> Any:
        try:
            return super().invoke(ctx)
        except KeyboardInterrupt:
            raise _Interrupted from None


app = typer.Typer(
    cls=_Group,
    name="uoht",
    help="Build hybrid underwater/open-air tracking manifests, sample pairs, train OSTrack and evaluate it with MBPP.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # plain help: brackets in help text stay literal, option names are never cut short
)


def _print_version(value: bool) -> None:
    if value:
        typer.echo(f"uoht {__version__}")
        raise typer.Exit()


@app.callback()
def _root(version: Annotated[bool, typer.Option("--version", callback=_print_version, is_eager=True,
                                                help="Print uoht's version and exit.")] = False) -> None:
    """Build hybrid underwater/open-air tracking manifests, sample pairs, train OSTrack and evaluate it with MBPP."""


def _summary(command: Callable[..., Any]) -> str:
    """A command's line in `uoht --help`: its docstring's first paragraph, up to a colon (click would cut it to the
    terminal's width with `...`; given explicitly, it is wrapped instead)."""
    first = (command.__doc__ or "").strip().split("\n\n")[0]
    return " ".join(first.split(": ")[0].split())


# Explicit registration, one line per stage, in pipeline order (no plugin discovery).
COMMANDS: tuple[tuple[str, Callable[..., Any]], ...] = (
    ("build-manifest", build.build_manifest_command),
    ("recipes", build.recipes_command),
    ("stats", stats.stats_command),
    ("pack", store_cli.pack_command),
    ("preview-pairs", preview_cli.preview_pairs_command),
    ("train", train_cli.train_command),
    ("eval", eval_cli.eval_command),
    ("score", score_cli.score_command),
    ("report", report_cli.report_command),
    ("pack-submission", pack_cli.pack_submission_command),
    ("track", track_cli.track_command),
    ("export", export_cli.export_command),
    ("view", view_cli.view_command),
    ("demo", demo.demo_command),
)
for _name, _command in COMMANDS:
    app.command(_name, short_help=_summary(_command))(_command)


def main() -> None:
    """Console-script entry point: every command's uoht, OS and interrupt errors end in one line and an exit code
    (`uoht_cli.output.exit_codes`), also those raised while typer parses arguments or runs callbacks."""
    console = output()
    try:
        with exit_codes(console):
            app()
    except typer.Exit as stop:
        raise SystemExit(stop.exit_code) from None
