"""`uoht demo` end to end on a tiny budget: every artefact exists and parses."""

import json
import os
from pathlib import Path

import cv2
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from uoht_cli.app import app
from uoht_data import load_manifest
from uoht_data.demo.pipeline import MARKER, _clear_previous_demo
from uoht_data.errors import UohtError


@pytest.mark.slow
def test_demo_writes_every_artefact(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    result = CliRunner().invoke(app, ["demo", "--out", str(out), "--minutes", "0.1"],
                                env={**os.environ, "COLUMNS": "200"})
    assert result.exit_code == 0, result.output
    for recipe, sources in (("ostrack", ["lasot", "got10k", "coco"]), ("uoht", ["lasot", "got10k", "coco", "ruod"])):
        manifest = load_manifest(out / "manifests" / recipe)
        assert sorted(set(manifest.column("source"))) == sorted(sources)
        assert pq.read_table(out / "manifests" / recipe / "rejects.parquet").num_rows == 0
        balance = json.loads((out / f"balance-{recipe}.json").read_text())
        assert set(balance["sources"]) == set(sources)
    underwater = {r: json.loads((out / f"balance-{r}.json").read_text())["domains"]["underwater"]["sample_share"]
                  for r in ("ostrack", "uoht")}
    assert 0 < underwater["ostrack"] < 0.1 < underwater["uoht"]  # the aquarium goldfish only vs a whole RUOD
    for png in ("balance.png", "pairs-ruod.png", "curves.png", "run/loss.png"):
        image = cv2.imread(str(out / png))
        assert image is not None and image.shape[0] > 100, png
    metrics = [json.loads(line) for line in (out / "run" / "metrics.jsonl").read_text().splitlines()]
    assert metrics and all(m["loss"] > 0 for m in metrics)
    assert (out / "run" / "last.pt").is_file()
    bench = json.loads((out / "data" / "UTB180-lookalike" / "benchmark.json").read_text())
    names = list(bench["lookalike"]["sequences"])
    for mode in ("no-mbpp", "mbpp"):
        for name in names:
            lines = (out / "results" / mode / f"{name}.txt").read_text().splitlines()
            assert len(lines) == bench["lookalike"]["sequences"][name]["last"]
        assert json.loads((out / "results" / mode / "timing.json").read_text())["fps"] > 0
    scores = json.loads((out / "scores.json").read_text())
    assert {"similar", "other"} <= set(scores["mbpp"]["subsets"]) and 0 <= scores["mbpp"]["auc"] <= 100
    report = (out / "report.md").read_text()
    assert "![balance](balance.png)" in report and f"{scores['mbpp']['auc']:.2f}" in report


def test_rerun_clears_only_a_folder_an_earlier_demo_wrote(tmp_path: Path) -> None:
    earlier = tmp_path / "demo"
    (earlier / "run").mkdir(parents=True)
    (earlier / MARKER).write_text("")
    (earlier / "report.md").write_text("old")
    _clear_previous_demo(earlier)
    assert list(earlier.iterdir()) == []
    user = tmp_path / "mine"
    user.mkdir()
    (user / "thesis.tex").write_text("keep")
    with pytest.raises(UohtError, match="does not hold an earlier demo"):
        _clear_previous_demo(user)
    assert (user / "thesis.tex").read_text() == "keep"
