"""The one place that prints for every `uoht` command, and the exit codes.

- results and tables go to stdout; progress, logs, warnings and errors go to stderr;
- text is printed literally: never read as rich markup (`[[sources]]`, `[/b]` stay as written), never wrapped
  (a message reads the same at any terminal width), control characters and undecodable file-name bytes escaped
  (so one message is one line);
- exit codes: 0 ok, 1 rejects under `--strict` or a check that failed, 2 unusable input, 130 interrupted.
"""

import functools
import re
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn, TypeVar

import typer
from rich.console import Console, RenderableType
from rich.measure import Measurement
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table
from rich.text import Text

from uoht_data.errors import CheckFailed, UohtError
from uoht_data.names import printable

EXIT_OK = 0
EXIT_CHECK_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130

_CONTROL = re.compile(r"[\x00-\x1f\x7f]")
# torch re-raises a DataLoader worker's exception with this preamble and the worker's whole traceback.
_WORKER_PREAMBLE = re.compile(r"^Caught \w+ in DataLoader worker process (\d+)\.\nOriginal Traceback")


def literal(text: str) -> str:
    """`text` as one printable line: control characters as escapes, undecodable file-name bytes as `\\xNN`."""
    return _CONTROL.sub(lambda m: m.group().encode("unicode_escape").decode("ascii"), printable(text))


def error_message(exc: BaseException) -> str:
    """The one line to show for `exc`; a DataLoader worker's error loses torch's preamble and traceback."""
    message = str(exc)
    found = _WORKER_PREAMBLE.match(message)
    if found:
        last = message.rstrip().splitlines()[-1]
        original = last.split(": ", 1)[1] if re.match(r"^[\w.]+: ", last) else last
        message = f"{original} (in DataLoader worker {found.group(1)})"
    return literal(message)


def _console(stderr: bool) -> Console:
    return Console(stderr=stderr, markup=False, highlight=False, emoji=False, soft_wrap=True)


@dataclass(frozen=True)
class Output:
    """stdout and stderr consoles of one command; make one with `output()`."""

    stdout: Console
    stderr: Console

    def result(self, text: str, style: str | None = None) -> None:
        """A result line (stdout)."""
        self.stdout.print(Text(literal(text), style=style or ""))

    def show(self, renderable: RenderableType) -> None:
        """A table (see `table`) on stdout, at least as wide as its numbers need: on a narrow terminal the text
        columns wrap, and if that is not enough the table runs past the edge rather than break a number."""
        unbounded = self.stdout.options.update_width(1 << 16)  # measured at the terminal's width it is clamped to it
        needed = Measurement.get(self.stdout, unbounded, renderable).minimum
        width = self.stdout.width
        self.stdout.width = max(width, needed)  # print(width=...) would clamp to the terminal's width
        try:
            self.stdout.print(renderable, crop=False)
        finally:
            self.stdout.width = width

    def info(self, text: str, style: str | None = None) -> None:
        """A log line (stderr)."""
        self.stderr.print(Text(literal(text), style=style or ""))

    def warn(self, text: str) -> None:
        self.stderr.print(Text.assemble(("warning: ", "yellow"), literal(text)))

    def wrote(self, path: Path, what: str = "") -> None:
        """The closing line of a command that wrote files: what it wrote, and where (stdout)."""
        self.result(f"wrote {path}" + (f": {what}" if what else ""))

    def fail(self, message: str, code: int = EXIT_BAD_INPUT) -> NoReturn:
        """Print `error: message` (one line, stderr) and exit with `code`."""
        self.stderr.print(Text.assemble(("error: ", "red"), literal(message)))
        raise typer.Exit(code)

    def progress(self, *, total_column: bool = True, transient: bool = False) -> Progress:
        """A progress display on stderr, shown only when stderr is a terminal (logs and pipes get none)."""
        columns = [TextColumn("{task.description:<14}", markup=False), BarColumn()]
        if total_column:
            columns.append(MofNCompleteColumn())
        columns.append(TimeElapsedColumn())
        return Progress(*columns, console=self.stderr, transient=transient, disable=not self.stderr.is_terminal)


def table(title: str, columns: tuple[str, ...], text: tuple[str, ...], wrap: tuple[str, ...] = (),
          **kwargs: Any) -> Table:
    """A results table: `text` columns left-aligned, the others numbers (right-aligned). Only the free-text
    columns in `wrap` ever wrap: names and numbers are never broken across lines (`Output.show` lets such a table
    run past a narrow terminal's edge instead)."""
    grid = Table(title=title, **kwargs)
    for column in columns:
        grid.add_column(column, justify="left" if column in text else "right", no_wrap=column not in wrap,
                        overflow="fold")  # never reached by no_wrap columns: `Output.show` gives them their width
    return grid


def output() -> Output:
    """Consoles for one command (made per call: no module-level state)."""
    return Output(stdout=_console(stderr=False), stderr=_console(stderr=True))


@contextmanager
def exit_codes(out: Output) -> Iterator[None]:
    """Turn uoht's errors into one line and an exit code: CheckFailed 1, UohtError / OSError 2, Ctrl-C 130."""
    try:
        yield
    except CheckFailed as exc:
        out.fail(error_message(exc), EXIT_CHECK_FAILED)
    except (UohtError, OSError) as exc:
        out.fail(error_message(exc), EXIT_BAD_INPUT)
    except KeyboardInterrupt:
        out.fail("interrupted", EXIT_INTERRUPTED)


F = TypeVar("F", bound=Callable[..., Any])


def guarded(command: F) -> F:
    """A command whose uoht, OS and interrupt errors end in one line and the exit code (see `exit_codes`)."""

    @functools.wraps(command)
    def run(*args: Any, **kwargs: Any) -> Any:
        with exit_codes(output()):
            return command(*args, **kwargs)

    return run  # type: ignore[return-value]


def out_file(path: Path, suffixes: tuple[str, ...], what: str) -> Path:
    """Check an output file path before any work: a known suffix, not a folder; its parent folders are created."""
    if path.suffix.lower() not in suffixes:
        raise UohtError(f"{what} must end in {' / '.join(suffixes)} (got {path.suffix or 'no suffix'!r})", path)
    if path.is_dir():
        raise UohtError(f"is a folder; {what} must be a file path", path)
    _make_parents(path)
    return path


def _make_parents(path: Path) -> None:
    parent = path.parent
    for folder in (parent, *parent.parents):
        if folder.exists() and not folder.is_dir():
            raise UohtError("is a file where a folder is expected", folder)
    parent.mkdir(parents=True, exist_ok=True)


def out_folder(path: Path, marker: str, what: str) -> Path:
    """Claim an output folder for a command: created if absent (with its parents); an existing non-empty folder
    is accepted only if it holds `marker` (the command wrote it before); a file in its place is refused."""
    if path.exists() and not path.is_dir():
        raise UohtError(f"is a file; {what} must be a folder", path)
    if path.is_dir() and any(path.iterdir()) and not (path / marker).is_file():
        raise UohtError(f"folder is not empty and was not written by uoht ({marker} missing); "
                        f"choose an empty or new folder for {what}", path)
    _make_parents(path)
    path.mkdir(exist_ok=True)
    (path / marker).touch()
    return path
