"""Reading a TOML file with errors that name it (specs, training configs)."""

import tomllib
from pathlib import Path

from uoht_data.errors import UohtError


def read_toml(path: Path, error: type[UohtError]) -> dict[str, object]:
    """Parse `path`; a missing file or bad TOML raises `error` naming the file."""
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise error("file not found", path) from None
    except tomllib.TOMLDecodeError as exc:
        raise error(f"not valid TOML: {exc}", path) from None
