"""Shared test helpers: spec writing and the CLI runner."""

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from uoht_data.workers import ensure_short_socket_dir

os.environ.setdefault("NO_ALBUMENTATIONS_UPDATE", "1")
ensure_short_socket_dir()  # the tests' own DataLoaders (not only PairDataset's) under a long TMPDIR

SHARED = Path(__file__).resolve().parents[2] / "shared"


def write_spec(path: Path, body: str, name: str = "test") -> Path:
    """A spec TOML at `path` with a name line and the given [[sources]] body."""
    path.write_text(f'name = "{name}"\nseed = 0\n{body}', encoding="utf-8")
    return path


@pytest.fixture
def shared_dir() -> Path:
    if not SHARED.is_dir():
        pytest.skip("../shared is not present")
    return SHARED


def one_source_spec(tmp_path: Path, kind: str, root: Path, **keys: object) -> Path:
    """`tmp_path/spec.toml` with one source of `kind` at `root`; extra keys as TOML values (JSON-compatible)."""
    import json

    lines = ['name = "t"', "[[sources]]", f'kind = "{kind}"', f'root = "{root}"']
    lines += [f"{key} = {json.dumps(value)}" for key, value in keys.items()]
    path = tmp_path / "spec.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture
def one_thread() -> Iterator[None]:
    """torch on one thread for the test (training tests compare losses run to run), restored afterwards."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
