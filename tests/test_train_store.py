"""`uoht train` from a packed frame store (`[data] store`, relative to the config like its other paths): the very
losses of the run from files, with the frame files gone; a stale, missing or damaged store is one error line (a
damaged one also from a DataLoader worker); `val_store` for the validation manifest."""

import json
import os
import shutil
import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from uoht_cli.app import app
from uoht_data.errors import TrainError
from uoht_data.manifest.build import build_manifest
from uoht_data.spec import load_spec
from uoht_data.store import pack_store
from uoht_data.tracker.train import read_metrics
from uoht_data.tracker.train_config import TrainConfig, config_from_table, config_to_toml

sys.path.insert(0, str(Path(__file__).parent))
from test_train import write_scene  # noqa: E402 - the trainer tests' scene: LaSOT video + RUOD images

UOHT = str(Path(sys.executable).with_name("uoht"))  # the console script next to this interpreter
pytestmark = pytest.mark.usefixtures("one_thread")  # conftest: torch on one thread, so runs repeat exactly


def _scene(tmp_path: Path) -> Path:
    """A folder with `manifest/`, its sources `lasot/` and `ruod/`, and `store/`, the manifest's frames packed."""
    folder = tmp_path / "scene"
    write_scene(folder)
    pack_store(folder / "manifest", folder / "store")
    return folder


def _move_sources(folder: Path) -> None:
    """Take the frame files away: from here on, reading one fails."""
    for source in ("lasot", "ruod"):
        shutil.move(folder / source, folder.parent / f"moved-{source}")


def _config(folder: Path, data: str = "", workers: int = 0) -> Path:
    """A tiny run's config in `folder`: 2 steps of 8 pairs; `data` is the [data] table's body."""
    path = folder / "train.toml"
    path.write_text(textwrap.dedent("""
        manifest = "manifest"
        [model]
        size = "tiny"
        [train]
        epochs = 1
        samples_per_epoch = 16
        batch_size = 8
        num_workers = {workers}
        seed = 0
        save_every = 1
        """).format(workers=workers) + (f"[data]\n{data}\n" if data else ""), encoding="utf-8")
    return path


def _losses(run: Path) -> list[tuple[float, ...]]:
    return [tuple(r[k] for k in ("loss", "loss_focal", "loss_giou", "loss_l1")) for r in
            read_metrics(run / "metrics.jsonl")]


def _lines(output: str) -> list[str]:
    return output.strip().splitlines()


def test_training_from_the_store_repeats_the_runs_losses_from_files(tmp_path: Path) -> None:
    work = _scene(tmp_path)
    runner = CliRunner()
    files = runner.invoke(app, ["train", str(_config(work)), "--out", str(tmp_path / "files"), "--no-progress",
                                 "--threads", "1"])
    assert files.exit_code == 0, files.output
    _move_sources(work)
    config = _config(work, 'store = "store"')
    stored = runner.invoke(app, ["train", str(config), "--out", str(tmp_path / "stored"), "--no-progress",
                                 "--threads", "1"])
    assert stored.exit_code == 0, stored.output
    assert len(_losses(tmp_path / "stored")) == 2
    assert _losses(tmp_path / "stored") == _losses(tmp_path / "files")  # bit for bit: the same pairs
    written = tomllib.loads((tmp_path / "stored" / "config.toml").read_text(encoding="utf-8"))
    assert written["data"] == {"store": str((work / "store").resolve())}  # resolved against the config's folder
    without = runner.invoke(app, ["train", str(_config(work)), "--out", str(tmp_path / "again"), "--no-progress"])
    assert without.exit_code == 2 and "cannot read image" in without.output  # the files are gone indeed


def test_a_stale_or_missing_store_is_one_error_line_before_training(tmp_path: Path) -> None:
    work = _scene(tmp_path)
    spec = work / "spec.toml"
    spec.write_text(spec.read_text(encoding="utf-8").replace('name = "train-test"', 'name = "renamed"'))
    build_manifest(load_spec(spec), work / "manifest")  # rebuilt from another spec since the pack
    runner = CliRunner()
    for store, what in (("store", "stale store"), ("nowhere", "not a uoht frame store")):
        out = tmp_path / f"run-{store}"
        result = runner.invoke(app, ["train", str(_config(work, f'store = "{store}"')), "--out", str(out),
                                     "--no-progress"], env={"COLUMNS": "40"})
        lines = _lines(result.output)
        assert result.exit_code == 2 and len(lines) == 1, result.output
        assert lines[0].startswith("error: ") and what in lines[0] and str(work / store) in lines[0]
        assert not (out / "metrics.jsonl").exists() and not (out / "last.pt").exists()


def test_a_damaged_shard_read_in_a_dataloader_worker_is_one_line_naming_it(tmp_path: Path) -> None:
    work = _scene(tmp_path)
    listed = json.loads((work / "store" / "store.json").read_text(encoding="utf-8"))["shards"]
    for name in listed:  # one bit flipped in every 4 KB page: whichever frame a worker reads first fails its check
        shard = work / "store" / name
        data = bytearray(shard.read_bytes())
        for at in range(0, len(data), 4096):
            data[at] ^= 0x10
        shard.write_bytes(bytes(data))
    config = _config(work, 'store = "store"', workers=2)
    result = subprocess.run([UOHT, "train", str(config), "--out", str(tmp_path / "run"), "--no-progress"],
                            capture_output=True, text=True, timeout=300,
                            env={**os.environ, "COLUMNS": "40", "NO_ALBUMENTATIONS_UPDATE": "1"})
    lines = _lines(result.stderr)
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert "shard-" in lines[0] and "checksum" in lines[0] and "DataLoader worker" in lines[0]


def test_val_store_reads_the_validation_manifests_frames(tmp_path: Path) -> None:
    work = _scene(tmp_path)
    runner = CliRunner()
    files = work / "files.toml"
    files.write_text(_config(work).read_text(encoding="utf-8").replace(
        'manifest = "manifest"\n', 'manifest = "manifest"\nval_manifest = "manifest"\n').replace(
        "seed = 0\n", "seed = 0\nval_samples = 8\n"), encoding="utf-8")
    stored = work / "stored.toml"
    stored.write_text(files.read_text(encoding="utf-8") + '[data]\nstore = "store"\nval_store = "store"\n',
                      encoding="utf-8")
    result = runner.invoke(app, ["train", str(files), "--out", str(tmp_path / "f"), "--no-progress", "--threads", "1"])
    assert result.exit_code == 0, result.output
    _move_sources(work)
    result = runner.invoke(app, ["train", str(stored), "--out", str(tmp_path / "s"), "--no-progress", "--threads", "1"])
    assert result.exit_code == 0, result.output
    val_loss = [r["val_loss"] for r in read_metrics(tmp_path / "s" / "metrics.jsonl", "val")]
    assert val_loss == [r["val_loss"] for r in read_metrics(tmp_path / "f" / "metrics.jsonl", "val")]
    assert len(val_loss) == 1 and np.isfinite(val_loss[0])


def test_store_keys_round_trip_and_a_val_store_needs_a_val_manifest(tmp_path: Path) -> None:
    path = tmp_path / "train.toml"
    config = config_from_table({"manifest": "m", "model": {"size": "tiny"}, "data": {"store": "../s"}}, path)
    assert config.store == str((tmp_path.parent / "s").resolve()) and config.val_store is None
    again = config_from_table(tomllib.loads(config_to_toml(config)), path)
    assert again == config
    with pytest.raises(TrainError, match="val_store is set without val_manifest") as error:
        config_from_table({"manifest": "m", "data": {"val_store": "s"}}, path)
    assert error.value.path == path
    with pytest.raises(TrainError, match="unknown key 'stores' in \\[data\\]"):
        config_from_table({"manifest": "m", "data": {"stores": "s"}}, path)
    with pytest.raises(ValueError, match="store is empty"):
        TrainConfig(manifest="m", size="tiny", store="")
    for key, table in (("data.store", {"manifest": "m", "data": {"store": "a\x00b"}}),
                       ("manifest", {"manifest": "\x00"})):
        with pytest.raises(TrainError, match=f"key '{key}' holds a NUL character") as error:
            config_from_table(table, path)
        assert error.value.path == path
