"""`uoht pack-submission`: the GOT-10k test / TrackingNet test server zip of a results folder, checked first."""

from pathlib import Path
from typing import Annotated

import typer

from uoht_cli.output import exit_codes, out_file, output
from uoht_data.errors import UohtError
from uoht_data.evaluation.submission import SUBMISSION_BENCHMARKS, pack_submission


def pack_submission_command(
    results: Annotated[Path, typer.Argument(help="Folder of <sequence>.txt results (what uoht eval writes).")],
    benchmark: Annotated[str, typer.Option(help="got10k-test or trackingnet-test.")],
    root: Annotated[Path, typer.Option(help="Dataset root: GOT-10k's (holding test/) or TrackingNet's (holding "
                                            "TEST/), for the sequence list and frame counts.")],
    out: Annotated[Path, typer.Option(help="The zip to write (.zip).")],
) -> None:
    """Zip RESULTS in the evaluation server's layout, after checking every test sequence is there with one box
    per frame: GOT-10k <seq>/<seq>_001.txt and <seq>_time.txt; TrackingNet <seq>.txt.

    A missing sequence, a wrong line count or a malformed line is one error line naming the file (exit 2).
    """
    console = output()
    with exit_codes(console):
        if benchmark not in SUBMISSION_BENCHMARKS:
            raise UohtError(f"--benchmark must be {' or '.join(SUBMISSION_BENCHMARKS)}, got {benchmark!r}")
        out_file(out, (".zip",), "--out")
        count = pack_submission(benchmark, root, results, out)
    console.info(f"{count} sequences of {benchmark} checked")
    console.wrote(out, f"{benchmark} submission")
