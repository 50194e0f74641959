"""`uoht preview-pairs`: a contact sheet of the template/search pairs the model is fed, to check them by eye."""

from collections import Counter
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from uoht_data.errors import UohtError


def preview_pairs_command(
    manifest: Annotated[Path, typer.Argument(help="Manifest folder (from `uoht build-manifest`).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="PNG to write.")],
    n: Annotated[int, typer.Option("-n", min=1, max=1024, help="Number of pairs.")] = 32,
    source: Annotated[str | None, typer.Option(help="Only this source (default: round-robin over all).")] = None,
    seed: Annotated[int, typer.Option(min=0, help="Seed of the rows and the pairs drawn.")] = 0,
) -> None:
    """Draw N pairs from MANIFEST and write a contact sheet of what the model is fed.

    Template and search crops with their boxes drawn and the applied augmentations written under each pair.
    A missing manifest or unknown source is exit 2.
    """
    from uoht_data.manifest.load import load_manifest  # heavy imports after argument parsing
    from uoht_data.pairs.preview import preview_pairs

    console = Console(stderr=True)
    try:
        metas = preview_pairs(load_manifest(manifest), out, n=n, source=source, seed=seed)
    except (UohtError, OSError) as exc:
        console.print(f"[red]error:[/] {exc}")
        raise typer.Exit(2) from None
    sources = Counter(meta["source"] for meta in metas)
    console.print(f"wrote {out}: {len(metas)} pairs ({', '.join(f'{k} {v}' for k, v in sources.items())})")
