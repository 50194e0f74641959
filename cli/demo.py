"""`uoht demo`: the whole pipeline end to end on synthetic data it writes itself."""

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from uoht_data.demo.pipeline import DemoConfig, run_demo


def demo_command(
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder for the data, manifests, run and report.")] = Path(
        "runs/demo"),
    minutes: Annotated[float, typer.Option(min=0.05, help="Training budget in minutes (wall clock).")] = 3.0,
    seed: Annotated[int, typer.Option(min=0, help="Seed of the synthetic data, sampling and training.")] = 0,
) -> None:
    """Run the whole pipeline end to end on synthetic data it writes itself, and write OUT/report.md.

    Writes small LaSOT/GOT-10k/COCO/RUOD-layout datasets and a UTB180-layout look-alike benchmark, builds both
    recipes' manifests, reports their balance, previews UOHT pairs, trains the tiny OSTrack for --minutes, evaluates
    it with and without MBPP and scores both.
    """
    from uoht_cli.app import app  # the demo runs the real sub-commands

    console = Console()

    def invoke(args: list[str]) -> int:
        code = app(args, standalone_mode=False)
        return 0 if code is None else int(code)

    try:
        report = run_demo(DemoConfig(out=out, minutes=minutes, seed=seed), invoke, console)
    except RuntimeError as exc:
        Console(stderr=True, soft_wrap=True).print(f"[red]error:[/] {exc}")
        raise typer.Exit(1) from None
    console.print(f"[bold green]demo finished:[/] {report}")
