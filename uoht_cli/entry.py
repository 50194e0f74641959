"""The `uoht` console script. Ctrl-C while the CLI's modules are still importing (torch, pyarrow and OpenCV take
~0.5 s) ends as it does during a command, in one `error: interrupted` line and exit code 130, not a traceback."""

import os

EXIT_INTERRUPTED = 130  # as `uoht_cli.output.EXIT_INTERRUPTED`, which may be the module whose import was cut short


def main() -> None:
    """Import the CLI, then run it (`uoht_cli.app.main`)."""
    try:
        from uoht_cli.app import main as run
    except KeyboardInterrupt:
        # Written here, not through uoht_cli.output (the one printing module): it may be half imported.
        os.write(2, b"error: interrupted\n")
        raise SystemExit(EXIT_INTERRUPTED) from None
    run()
