"""The `uoht` app as a whole: version, the command list, and a light package import."""

import subprocess
import sys

from typer.testing import CliRunner

from uoht_cli.app import app
from uoht_data import __version__

COMMANDS = ["build-manifest", "stats", "preview-pairs", "train", "eval", "score", "pack-submission", "track", "export",
            "demo"]


def test_version_and_commands_in_pipeline_order() -> None:
    runner = CliRunner()
    assert runner.invoke(app, ["--version"]).output.strip() == f"uoht {__version__}"
    listing = runner.invoke(app, ["--help"], env={"COLUMNS": "200"}).output
    commands = listing[listing.index("Commands"):]
    positions = [commands.index(f" {name} ") for name in COMMANDS]
    assert positions == sorted(positions)
    for name in COMMANDS:
        help_text = runner.invoke(app, [name, "--help"], env={"COLUMNS": "200"})
        assert help_text.exit_code == 0 and "Usage:" in help_text.output


def test_importing_the_package_and_the_cli_does_not_import_torch() -> None:
    code = "import sys, uoht_data, uoht_cli.app; from uoht_data import load_manifest, HybridSampler; " \
           "print('torch' in sys.modules, 'pandas' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False", "False"]


def test_help_shows_every_option_name_whole_at_80_columns() -> None:
    import typer

    runner = CliRunner()
    group = typer.main.get_command(app)
    for name, command in group.commands.items():
        shown = runner.invoke(app, [name, "--help"], env={"COLUMNS": "80"}).output
        assert max(len(line) for line in shown.splitlines()) <= 80, name
        for param in command.params:
            for option in param.opts:
                if option.startswith("--"):
                    assert option in shown, (name, option)
