"""Replacing a manifest: only uoht manifests are replaced, the swap is atomic, killed builds are recovered."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import write_spec

from uoht_data.errors import ManifestError
from uoht_data.layouts import write_lasot_sequence
from uoht_data.manifest.build import build_manifest
from uoht_data.manifest.install import exchange, recover
from uoht_data.manifest.load import load_manifest
from uoht_data.spec import load_spec


def _lasot(tmp_path: Path, count: int) -> Path:
    root = tmp_path / "LaSOT"
    for k in range(count):
        write_lasot_sequence(root, f"bird-{k + 1}", np.tile(np.array([[1, 2, 30, 40]], dtype=float), (20, 1)))
    return write_spec(tmp_path / "s.toml", f'[[sources]]\nkind = "lasot"\nroot = "{root}"\nsplit = "all"\n'
                                           "verify_images = false\n")


def _files(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def _hidden(tmp_path: Path) -> list[str]:
    return sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".m.") and p.name != ".m.uoht-lock")


def _browser_extension(folder: Path) -> dict[str, bytes]:
    (folder / "src").mkdir(parents=True)
    (folder / "manifest.json").write_text(json.dumps({"manifest_version": 3, "name": "my extension"}))
    (folder / "background.js").write_text("chrome.runtime.onInstalled.addListener(() => {});\n")
    (folder / "src" / "main.py").write_text("print('hello')\n")
    return _files(folder)


def test_browser_extension_folder_is_refused_with_exit_2(tmp_path: Path) -> None:
    """The reported data loss: a folder with someone else's manifest.json is never replaced."""
    out = tmp_path / "myext"
    before = _browser_extension(out)
    done = subprocess.run([sys.executable, "-c", "from uoht_cli.app import main; main()", "build-manifest",
                           str(_lasot(tmp_path, 2)), "--out", str(out)], capture_output=True, text=True)
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert "not a uoht manifest" in done.stderr and "format" in done.stderr
    assert _files(out) == before


@pytest.mark.parametrize("damage", ["extra-file", "no-marker", "missing-partition", "json-list", "not-utf8"])
def test_manifest_like_folders_are_refused(tmp_path: Path, damage: str) -> None:
    spec = load_spec(_lasot(tmp_path, 2))
    out = tmp_path / "m"
    build_manifest(spec, out)
    info = json.loads((out / "manifest.json").read_text())
    if damage == "extra-file":
        (out / "notes.txt").write_text("mine")
    elif damage == "no-marker":
        del info["format"]
        (out / "manifest.json").write_text(json.dumps(info))
    elif damage == "missing-partition":
        (out / "frames" / "source=lasot" / "part-0.parquet").unlink()
    elif damage == "json-list":
        (out / "manifest.json").write_text("[]")
    else:
        (out / "manifest.json").write_bytes(b'{"format": "\xff"}')
    before = _files(out)
    with pytest.raises(ManifestError, match="not a uoht manifest"):
        build_manifest(spec, out)
    assert _files(out) == before


def test_empty_folder_and_earlier_manifest_are_replaced(tmp_path: Path) -> None:
    spec_path = _lasot(tmp_path, 2)
    out = tmp_path / "m"
    out.mkdir()
    build_manifest(load_spec(spec_path), out)
    assert len(load_manifest(out)) == 2
    write_lasot_sequence(tmp_path / "LaSOT", "bird-3", np.ones((5, 4)))
    for use_exchange in (True, False):
        build_manifest(load_spec(spec_path), out, use_exchange=use_exchange)
        assert len(load_manifest(out)) == 3 and _hidden(tmp_path) == []


def test_exchange_swaps_two_folders(tmp_path: Path) -> None:
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    (tmp_path / "a" / "x").write_text("a")
    (tmp_path / "b" / "y").write_text("b")
    if not exchange(tmp_path / "a", tmp_path / "b"):
        pytest.skip("renameat2(RENAME_EXCHANGE) is not supported here")
    assert [p.name for p in (tmp_path / "a").iterdir()] == ["y"]
    assert [p.name for p in (tmp_path / "b").iterdir()] == ["x"]


KILL = """
import os, signal, sys
from uoht_data.manifest.build import build_manifest
from uoht_data.spec import load_spec

def kill_at(step):
    if step == sys.argv[3]:
        os.kill(os.getpid(), signal.SIGKILL)

build_manifest(load_spec(sys.argv[1]), sys.argv[2], use_exchange=sys.argv[4] == "1", on_step=kill_at)
"""

# (swap, step killed after, sequences at --out right after the kill (None: missing), after recovery)
STEPS = [
    (True, "written", 2, 2),
    (True, "exchanged", 3, 3),
    (True, "old-removed", 3, 3),
    (False, "written", 2, 2),
    (False, "moved-aside", None, 2),
    (False, "moved-in", 3, 3),
    (False, "old-removed", 3, 3),
]


@pytest.mark.parametrize(("use_exchange", "step", "at_kill", "recovered"), STEPS)
def test_build_killed_at_each_swap_step(tmp_path: Path, use_exchange: bool, step: str, at_kill: int | None,
                                        recovered: int) -> None:
    """SIGKILL after each step of the final swap: `--out` holds the complete old (2 sequences) or new (3) manifest
    (with the exchange swap at every instant; with the fallback the old one is moved back at the next start), and
    the next build leaves no hidden folder behind."""
    if use_exchange and not exchange(tmp_path, tmp_path):
        pytest.skip("renameat2(RENAME_EXCHANGE) is not supported here")
    spec_path = _lasot(tmp_path, 2)
    out = tmp_path / "m"
    build_manifest(load_spec(spec_path), out)
    old = _files(out)
    write_lasot_sequence(tmp_path / "LaSOT", "bird-3", np.ones((5, 4)))
    done = subprocess.run([sys.executable, "-c", KILL, str(spec_path), str(out), step, "1" if use_exchange else "0"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == -9, done.stderr
    if at_kill is None:
        assert not out.exists()
    else:
        assert len(load_manifest(out)) == at_kill
        if at_kill == 2:
            assert _files(out) == old
    recover(out)
    assert _hidden(tmp_path) == []
    assert len(load_manifest(out)) == recovered
    if recovered == 2:
        assert _files(out) == old
    build_manifest(load_spec(spec_path), out)
    assert len(load_manifest(out)) == 3 and _hidden(tmp_path) == []


@pytest.mark.parametrize("step", ["scanned lasot", "frames lasot"])
def test_build_killed_while_its_frames_stream_keeps_the_old_manifest(tmp_path: Path, step: str) -> None:
    """SIGKILL once the shards' frame rows are being written into the hidden build folder (row groups on the writer
    thread, `FramesStream`): `--out` keeps the old manifest byte for byte, the next start removes the half-written
    folder, and the next build completes."""
    spec_path = _lasot(tmp_path, 2)
    out = tmp_path / "m"
    build_manifest(load_spec(spec_path), out)
    old = _files(out)
    for k in range(3, 12):
        write_lasot_sequence(tmp_path / "LaSOT", f"bird-{k}", np.ones((30, 4)))
    done = subprocess.run([sys.executable, "-c", KILL, str(spec_path), str(out), step, "1"], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == -9, done.stderr
    assert _files(out) == old and len(_hidden(tmp_path)) == 1
    recover(out)
    assert _hidden(tmp_path) == [] and _files(out) == old
    build_manifest(load_spec(spec_path), out)
    assert len(load_manifest(out)) == 11 and _hidden(tmp_path) == []


def test_leftovers_of_a_live_build_are_left_alone(tmp_path: Path) -> None:
    """A hidden folder whose process still runs (here: this one) may be another build in progress."""
    spec = load_spec(_lasot(tmp_path, 1))
    busy = tmp_path / f".m.tmp-{os.getpid()}-0000abcd"
    busy.mkdir()
    (busy / "part").write_text("being written")
    build_manifest(spec, tmp_path / "m")
    assert (busy / "part").read_text() == "being written"
