"""Every sub-command against a table of bad inputs: the exit code, one line on stderr, no traceback, and the file's
name and any bracketed text printed literally (never eaten as rich markup, never wrapped at the terminal width)."""

import json
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
from typer.testing import CliRunner

from uoht_cli.app import app
from uoht_data.demo.data import write_lasot_like, write_ruod_like
from uoht_data.evaluation.synthetic import write_lookalike_benchmark

UOHT = str(Path(sys.executable).with_name("uoht"))  # the console script next to this interpreter


@dataclass(frozen=True)
class World:
    """Small real-layout data in a folder whose path holds `[/b]` (the folder `data[` and inside it `b]`)."""

    root: Path
    spec: Path
    manifest: Path
    benchmark: Path
    checkpoint: Path
    config: Path


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> World:
    import torch

    from uoht_data.tracker.checkpoint import save_checkpoint
    from uoht_data.tracker.model import create_tracker

    root = tmp_path_factory.mktemp("cli") / "data[" / "b]"
    lasot = write_lasot_like(root / "LaSOT", seed=0, per_class=1, frames=24)
    ruod = write_ruod_like(root / "RUOD", seed=0, images=4)
    spec = root / "spec.toml"
    spec.write_text(f'name = "w"\n[[sources]]\nkind = "lasot"\nroot = "{lasot}"\nsplit = "all"\n'
                    f'[[sources]]\nkind = "ruod"\nroot = "{ruod}"\nsplit = "train"\n', encoding="utf-8")
    manifest = root / "manifest"
    built = CliRunner().invoke(app, ["build-manifest", str(spec), "--out", str(manifest)])
    assert built.exit_code == 0, built.output
    benchmark = root / "bench"
    write_lookalike_benchmark(benchmark, num_sequences=1, seed=0, num_frames=4)
    torch.manual_seed(0)
    checkpoint = save_checkpoint(root / "tiny.pt", create_tracker("tiny"))
    config = root / "train.toml"
    config.write_text(f'manifest = "{manifest}"\n[model]\nsize = "tiny"\n[train]\nepochs = 1\n'
                      "samples_per_epoch = 8\nbatch_size = 4\nnum_workers = 2\n", encoding="utf-8")
    return World(root, spec, manifest, benchmark, checkpoint, config)


def _bad_files(folder: Path) -> dict[str, Path]:
    """Checkpoint-shaped files that are not checkpoints, named with brackets."""
    folder.mkdir(parents=True, exist_ok=True)
    files = {"text": b"hello, I am not a checkpoint\n", "empty": b"",
             "random": bytes(range(256)) * 40}
    paths = {}
    for name, content in files.items():
        paths[name] = folder / f"{name}[x].pt"
        paths[name].write_bytes(content)
    return paths


# (id, arguments from (world, scratch folder), exit code, texts that must appear literally on stderr)
CASES = [
    ("spec missing", lambda w, t: ["build-manifest", str(t / "no[/b]spec.toml"), "--out", str(t / "m")], 2,
     ["no[/b]spec.toml"]),
    ("spec is a folder", lambda w, t: ["build-manifest", str(w.root), "--out", str(t / "m")], 2, ["b]"]),
    ("spec typo [modle]", lambda w, t: ["build-manifest", _write(t / "typo.toml", 'name = "t"\n[modle]\nx = 1\n'),
                                        "--out", str(t / "m")], 2, ["[modle]", "[[sources]]", "typo.toml"]),
    ("spec root with [/b]", lambda w, t: ["build-manifest", _write(
        t / "s.toml", f'name = "t"\n[[sources]]\nkind = "lasot"\nroot = "{t / "gone[" / "b]"}"\n'),
        "--out", str(t / "m")], 2, ["gone[/b]"]),
    ("build unknown --engine", lambda w, t: ["build-manifest", str(w.spec), "--out", str(t / "m"), "--engine",
                                             "[spark]"], 2, ["unknown build engine '[spark]'"]),
    ("stats missing manifest", lambda w, t: ["stats", str(t / "none[/b]")], 2, ["none[/b]"]),
    ("stats on a file", lambda w, t: ["stats", str(w.spec)], 2, ["spec.toml"]),
    ("stats --json bad suffix", lambda w, t: ["stats", str(w.manifest), "--json", str(t / "r[x].xyz")], 2,
     ["r[x].xyz", ".json"]),
    ("stats --compare typo", lambda w, t: ["stats", str(w.manifest), "--compare", str(t / "runs" / "typo")], 2,
     ["no such manifest folder or spec file"]),
    ("stats bad --weights", lambda w, t: ["stats", str(w.manifest), "--weights", "lasot=[1]"], 2, ["lasot=[1]"]),
    ("preview --out folder", lambda w, t: ["preview-pairs", str(w.manifest), "--out", str(w.root)], 2,
     ["is a folder"]),
    ("preview --out .webpx", lambda w, t: ["preview-pairs", str(w.manifest), "--out", str(t / "p[/b].webpx")], 2,
     ["p[/b].webpx", ".webpx"]),
    ("preview unknown source", lambda w, t: ["preview-pairs", str(w.manifest), "--out", str(t / "p.png"),
                                             "--source", "[x]"], 2, ["no source '[x]'"]),
    ("train config missing", lambda w, t: ["train", str(t / "c[/b].toml"), "--out", str(t / "run")], 2,
     ["c[/b].toml"]),
    ("train config typo [modle]", lambda w, t: ["train", _write(t / "c.toml", '[modle]\nsize = "tiny"\n'),
                                                "--out", str(t / "run")], 2, ["[modle]", "[model]", "[train]"]),
    ("train --out is a file", lambda w, t: ["train", str(w.config), "--out", str(w.spec)], 2, ["spec.toml"]),
    ("eval text checkpoint", lambda w, t: _eval(w, t, _bad_files(t)["text"]), 2, ["text[x].pt"]),
    ("eval empty checkpoint", lambda w, t: _eval(w, t, _bad_files(t)["empty"]), 2, ["empty[x].pt"]),
    ("eval random checkpoint", lambda w, t: _eval(w, t, _bad_files(t)["random"]), 2, ["random[x].pt"]),
    ("eval truncated checkpoint", lambda w, t: _eval(w, t, _truncated(w, t)), 2, ["cut[x].pt"]),
    ("eval missing root", lambda w, t: ["eval", str(w.checkpoint), "--benchmark", str(w.benchmark / "benchmark.json"),
                                        "--root", str(t / "r[/b]"), "--out", str(t / "res")], 2, ["r[/b]"]),
    ("eval --out is a file", lambda w, t: ["eval", str(w.checkpoint), "--benchmark",
                                           str(w.benchmark / "benchmark.json"), "--root", str(w.benchmark),
                                           "--out", str(w.spec)], 2, ["spec.toml"]),
    ("score --plot .xyz", lambda w, t: ["score", "--benchmark", str(w.benchmark / "benchmark.json"), "--root",
                                        str(w.benchmark), "--results", str(w.benchmark), "--plot",
                                        str(t / "c[/b].xyz")], 2, ["c[/b].xyz"]),
    ("score missing results", lambda w, t: ["score", "--benchmark", str(w.benchmark / "benchmark.json"), "--root",
                                            str(w.benchmark), "--results", str(t / "res[/b]")], 2, ["res[/b]"]),
    ("pack-submission missing sequence", lambda w, t: ["pack-submission", _results(t), "--benchmark",
                                                       "trackingnet-test", "--root", _tn_root(t), "--out",
                                                       str(t / "s.zip")], 2,
     ["r[x]", "no result for sequence b[1]"]),
    ("pack-submission --out .tar", lambda w, t: ["pack-submission", str(t), "--benchmark", "got10k-test", "--root",
                                                 str(t), "--out", str(t / "s[/b].tar")], 2, ["s[/b].tar", ".zip"]),
    ("pack-submission unknown benchmark", lambda w, t: ["pack-submission", str(t), "--benchmark", "[lasot]",
                                                        "--root", str(t), "--out", str(t / "s.zip")], 2,
     ["[lasot]", "got10k-test or trackingnet-test"]),
    ("score got10k-val missing list", lambda w, t: ["score", "--benchmark", "got10k-val", "--root", str(t / "g[/b]"),
                                                    "--results", str(t)], 2, ["g[/b]"]),
    ("score --radar .xyz", lambda w, t: ["score", "--benchmark", str(w.benchmark / "benchmark.json"), "--root",
                                         str(w.benchmark), "--results", str(w.benchmark), "--radar",
                                         str(t / "r[/b].xyz")], 2, ["r[/b].xyz", "--radar"]),
    ("score --lasot-attributes missing", lambda w, t: ["score", "--benchmark", str(w.benchmark / "benchmark.json"),
                                                       "--root", str(w.benchmark), "--results", _copy_gt(w, t),
                                                       "--attributes", "--lasot-attributes", str(t / "att[/b]")], 2,
     ["att[/b]", "attribute folder"]),
    ("track bad --init", lambda w, t: _track(w, "1,2,[x]"), 2, ["--init", "1,2,[x]"]),
    ("track --init outside the frame", lambda w, t: _track(w, "5000,5,10,10"), 2, ["outside the"]),
    ("track --init without size", lambda w, t: _track(w, "5,5,0,10"), 2, ["has no size"]),
    ("track missing source", lambda w, t: ["track", str(t / "no[/b]video.mp4"), "--checkpoint", str(w.checkpoint),
                                           "--init", "1,1,5,5"], 2, ["no[/b]video.mp4"]),
    ("track unreadable video", lambda w, t: ["track", _write(t / "v[x].mp4", "not a video"), "--checkpoint",
                                             str(w.checkpoint), "--init", "1,1,5,5"], 2, ["v[x].mp4", "cannot open"]),
    ("track absent camera", lambda w, t: ["track", "97", "--checkpoint", str(w.checkpoint), "--init", "1,1,5,5"], 2,
     ["cannot open camera 97"]),
    ("track --out .csv", lambda w, t: _track(w, "1,1,5,5") + ["--out", str(t / "b[x].csv")], 2, ["b[x].csv", ".txt"]),
    ("export text checkpoint", lambda w, t: ["export", str(_bad_files(t)["text"]), "--onnx", str(t / "m.onnx")], 2,
     ["text[x].pt"]),
    ("export --onnx .xyz", lambda w, t: ["export", str(w.checkpoint), "--onnx", str(t / "m[/b].xyz")], 2,
     ["m[/b].xyz", ".onnx"]),
    ("demo into a user's folder", lambda w, t: ["demo", "--out", str(w.root)], 2, ["b]", ".uoht-demo"]),
    ("eval --render is a file", lambda w, t: [*_eval(w, t, w.checkpoint), "--render", str(w.spec)], 2, ["spec.toml"]),
    ("eval Latin-1 benchmark", lambda w, t: ["eval", str(w.checkpoint), "--benchmark", _latin1(t), "--root",
                                             str(w.benchmark), "--out", str(t / "res")], 2, ["b[x].json", "UTF-8"]),
    ("score subsets not a list", lambda w, t: ["score", "--benchmark", _bad_subsets(t), "--root", str(w.benchmark),
                                               "--results", str(w.benchmark)], 2, ["b[x].json", "mine.subsets.x"]),
    ("score --csv .txt", lambda w, t: ["score", "--benchmark", str(w.benchmark / "benchmark.json"), "--root",
                                       str(w.benchmark), "--results", str(w.benchmark), "--csv", str(t / "s[/b].txt")],
     2, ["s[/b].txt", ".csv"]),
    ("score --table html", lambda w, t: ["score", "--benchmark", str(w.benchmark / "benchmark.json"), "--root",
                                         str(w.benchmark), "--results", str(w.benchmark), "--table", "[html]"], 2,
     ["--table must be md or latex", "[html]"]),
]


def _copy_gt(w: World, t: Path) -> str:
    """A results folder holding the benchmark's ground truth as its result."""
    return str(Path(_write(t / "res" / "Video_0001.txt",
                           (w.benchmark / "Video_0001" / "groundtruth_rect.txt").read_text())).parent)


def _results(t: Path) -> str:
    """A results folder `r[x]` holding a result for another sequence only."""
    return str(Path(_write(t / "r[x]" / "a.txt", "1,2,3,4\n")).parent)


def _tn_root(t: Path) -> str:
    """A TrackingNet TEST layout with one sequence `b[1]` of two frames."""
    root = t / "tn"
    _write(root / "TEST" / "anno" / "b[1].txt", "1,2,3,4\n")
    for i in range(2):
        _write(root / "TEST" / "frames" / "b[1]" / f"{i}.jpg", "")
    return str(root)


def _latin1(t: Path) -> str:
    path = t / "b[x].json"
    path.write_bytes('{"Blåhaj": {"sequences": {}}}'.encode("latin-1"))
    return str(path)


def _bad_subsets(t: Path) -> str:
    path = t / "b[x].json"
    entry = {"path": "a", "first": 1, "last": 2, "anno": "a.txt"}
    path.write_text(json.dumps({"mine": {"sequences": {"A": entry}, "subsets": {"x": 5}}}), encoding="utf-8")
    return str(path)


def _write(path: Path, text: str) -> str:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return str(path)


def _eval(w: World, t: Path, checkpoint: Path) -> list[str]:
    return ["eval", str(checkpoint), "--benchmark", str(w.benchmark / "benchmark.json"), "--root", str(w.benchmark),
            "--out", str(t / "res")]


def _track(w: World, init: str) -> list[str]:
    return ["track", str(w.benchmark / "Video_0001" / "imgs"), "--checkpoint", str(w.checkpoint), "--init", init]


def _truncated(w: World, t: Path) -> Path:
    cut = t / "cut[x].pt"
    t.mkdir(parents=True, exist_ok=True)
    cut.write_bytes(w.checkpoint.read_bytes()[:5000])
    return cut


def _assert_one_error_line(stderr: str, code: int, expected_code: int, texts: list[str]) -> None:
    assert code == expected_code, stderr
    assert "Traceback" not in stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), stderr
    for text in texts:
        assert text in lines[0], (text, lines[0])


@pytest.mark.parametrize(("args", "code", "texts"), [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_is_one_literal_line_in_process(world: World, tmp_path: Path, args, code: int,
                                                 texts: list[str]) -> None:
    result = CliRunner().invoke(app, args(world, tmp_path), env={"COLUMNS": "40"})
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    _assert_one_error_line(result.stderr, result.exit_code, code, texts)


SUBPROCESS_CASES = ["spec typo [modle]", "stats missing manifest", "preview --out .webpx", "eval text checkpoint",
                    "score --plot .xyz", "train config typo [modle]",
                    "track bad --init", "track unreadable video"]


@pytest.mark.parametrize("name", SUBPROCESS_CASES)
def test_bad_input_is_one_literal_line_from_the_console_script(world: World, tmp_path: Path, name: str) -> None:
    _, args, code, texts = next(c for c in CASES if c[0] == name)
    env = {**os.environ, "COLUMNS": "40"}
    done = subprocess.run([UOHT, *args(world, tmp_path)], capture_output=True, text=True, env=env, timeout=120)
    _assert_one_error_line(done.stderr, done.returncode, code, texts)


def test_a_path_with_markup_in_an_annotation_does_not_crash_the_printer(tmp_path: Path) -> None:
    """A lenient build whose reject quotes `[/b]` from an annotation line prints it literally (exit 0)."""
    lasot = write_lasot_like(tmp_path / "LaSOT[" / "b]", seed=0, per_class=1, frames=6)
    truth = next(lasot.glob("*/*/groundtruth.txt"))
    lines = truth.read_text().splitlines()
    lines[2] = "[/b],1,2,3"
    truth.write_text("\n".join(lines) + "\n")
    spec = _write(tmp_path / "s.toml", f'name = "t"\n[[sources]]\nkind = "lasot"\nroot = "{lasot}"\nsplit = "all"\n')
    result = CliRunner().invoke(app, ["build-manifest", spec, "--out", str(tmp_path / "m")], env={"COLUMNS": "40"})
    assert result.exit_code == 0 and result.exception is None, result.output
    assert "[/b]" in result.stdout and "Traceback" not in result.output
    assert f"wrote {tmp_path / 'm'}" in result.stdout.replace("\n", "")


@pytest.mark.slow
def test_a_deleted_image_in_a_dataloader_worker_is_one_line(world: World, tmp_path: Path) -> None:
    """The error raised in worker process 0 of 2 reaches the user as its own message, not torch's 27 lines."""
    import shutil

    data = tmp_path / "copy"
    shutil.copytree(world.root / "RUOD", data / "RUOD")
    for image in (data / "RUOD" / "RUOD_pic" / "train").iterdir():
        image.unlink()
    spec = _write(tmp_path / "s.toml", f'name = "t"\n[[sources]]\nkind = "ruod"\nroot = "{data / "RUOD"}"\n'
                                       'split = "train"\nverify_images = false\n')
    assert CliRunner().invoke(app, ["build-manifest", spec, "--out", str(tmp_path / "m")]).exit_code == 0
    config = _write(tmp_path / "train.toml", world.config.read_text().replace(str(world.manifest),
                                                                             str(tmp_path / "m")))
    env = {**os.environ, "COLUMNS": "40"}
    done = subprocess.run([UOHT, "train", config, "--out", str(tmp_path / "run"), "--no-progress"],
                          capture_output=True, text=True, env=env, timeout=300)
    _assert_one_error_line(done.stderr, done.returncode, 2, ["cannot read image", "in DataLoader worker"])


def test_results_go_to_stdout_and_every_writing_command_says_what_it_wrote(world: World, tmp_path: Path) -> None:
    runner = CliRunner()
    report = tmp_path / "deep" / "er" / "balance.json"
    stats = runner.invoke(app, ["stats", str(world.manifest), "--json", str(report)], env={"COLUMNS": "40"})
    assert stats.exit_code == 0 and stats.stderr == ""
    assert f"wrote {report}" in stats.stdout.replace("\n", "") and json.loads(report.read_text())["sources"]
    sheet = tmp_path / "p.png"
    preview = runner.invoke(app, ["preview-pairs", str(world.manifest), "--out", str(sheet), "-n", "2"])
    assert preview.exit_code == 0 and preview.stdout.startswith(f"wrote {sheet}: 2 pairs")


def test_literal_makes_one_printable_line_of_any_text() -> None:
    from uoht_cli.output import literal

    name = b"seq\xff[/b]\nnext".decode("utf-8", "surrogateescape")  # as os.listdir returns a non-UTF-8 name
    assert literal(name) == "seq\\xff[/b]\\nnext"
    assert literal("json \ud800 NUL \x00") == "json \\ud800 NUL \\x00"


def test_ctrl_c_while_the_cli_imports_is_one_line_and_exit_130() -> None:
    """The console script's entry (`uoht_cli.entry:main`) with Ctrl-C arriving while `uoht_cli.app` imports (made
    to happen there by an import hook, not by timing a signal)."""
    code = ("import sys\n"
            "class Interrupt:\n"
            "    def find_spec(self, name, path=None, target=None):\n"
            "        if name == 'uoht_cli.app':\n"
            "            raise KeyboardInterrupt\n"
            "sys.meta_path.insert(0, Interrupt())\n"
            "from uoht_cli.entry import main\n"
            "main()\n")
    done = subprocess.run([sys.executable, "-c", code, "--version"], capture_output=True, text=True)
    assert (done.returncode, done.stderr, done.stdout) == (130, "error: interrupted\n", "")
    version = subprocess.run([UOHT, "--version"], capture_output=True, text=True)
    assert version.returncode == 0 and version.stdout.startswith("uoht ") and not version.stderr
