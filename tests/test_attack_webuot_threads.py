"""Ctrl-C in every part of a command: also while typer parses the arguments (an option's callback running), before
the command's own guard (`output.exit_codes`) is entered, it is one `error: interrupted` line and exit 130. Found
by SIGINT sent at random times to `uoht build-manifest` of a WebUOT-1M root (150 clips, the reader's threads):
about one run in ten ended with exit 130 and nothing printed, typer having turned the KeyboardInterrupt raised in
its argument parsing into a silent Exit(130)."""

import subprocess
import sys

CODE = """
import typer
from uoht_cli.app import _Group, main

app = typer.Typer(cls=_Group, add_completion=False)

def _interrupted(value: str) -> str:
    raise KeyboardInterrupt  # Ctrl-C arriving while typer parses the arguments

@app.command()
def build(spec: str = typer.Argument(..., callback=_interrupted)) -> None:
    print("ran")

@app.command()
def other() -> None:
    pass

import uoht_cli.app
uoht_cli.app.app = app
main()
"""


def test_ctrl_c_while_typer_parses_the_arguments_is_one_line_and_exit_130() -> None:
    done = subprocess.run([sys.executable, "-c", CODE, "build", "spec.toml"], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 130
    assert done.stderr == "error: interrupted\n"
    assert done.stdout == ""
