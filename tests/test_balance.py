"""Balance report numbers on a hand-built manifest, the weights parser, --compare recipes, the PNG and `uoht stats`."""

import json
import math
import textwrap
from pathlib import Path

import numpy as np
import pytest
from conftest import write_spec
from typer.testing import CliRunner

from uoht_cli.app import app
from uoht_data.balance import Recipe, balance_report, headline, parse_weights, plot_balance, recipe_for
from uoht_data.errors import SamplingError
from uoht_data.layouts import write_lasot_sequence
from uoht_data.manifest.build import build_manifest
from uoht_data.manifest.load import Manifest, load_manifest
from uoht_data.spec import load_spec

# Source "open" (open-air): cat x2, dog x1; source "sea" (domain = "underwater"): shark x1, goldfish x3.
# Equal weights -> each source 1/2; within "sea" shark 1/8 and goldfish 3/8 of all draws.
OPEN = {"cat-1": 30, "cat-2": 40, "dog-1": 50}
SEA = {"shark-1": 20, "goldfish-1": 25, "goldfish-2": 30, "goldfish-3": 35}


def _write(root: Path, sequences: dict[str, int]) -> None:
    for name, frames in sequences.items():
        write_lasot_sequence(root, name, np.tile([5, 5, 10, 10], (frames, 1)))


def _build(folder: Path, sea_weight: float = 1.0, name: str = "hand") -> Manifest:
    _write(folder / "O", OPEN)
    _write(folder / "S", SEA)
    spec = write_spec(folder / f"{name}.toml", textwrap.dedent(f"""
        [[sources]]
        kind = "lasot"
        name = "open"
        root = "O"
        split = "all"
        verify_images = false
        [[sources]]
        kind = "lasot"
        name = "sea"
        root = "S"
        split = "all"
        domain = "underwater"
        weight = {sea_weight}
        verify_images = false
        """), name=name)
    build_manifest(load_spec(spec), folder / f"manifest-{name}")
    return load_manifest(folder / f"manifest-{name}")


@pytest.fixture(scope="module")
def manifest(tmp_path_factory: pytest.TempPathFactory) -> Manifest:
    return _build(tmp_path_factory.mktemp("balance"))


def test_per_source_and_domain_numbers(manifest: Manifest) -> None:
    report = balance_report(manifest)
    assert set(report) == {"sources", "domains", "classes", "summary"}
    open_air, sea = report["sources"]["open"], report["sources"]["sea"]
    assert (open_air["sequences"], open_air["eligible"], open_air["frames"], open_air["classes"]) == (3, 3, 120, 2)
    assert (sea["sequences"], sea["frames"], sea["visible_frames"], sea["underwater_sequences"]) == (4, 110, 110, 4)
    assert open_air["weight"] == 1.0 and open_air["sample_share"] == pytest.approx(0.5)
    assert open_air["underwater_share"] == 0.0 and sea["underwater_share"] == pytest.approx(1.0)
    assert report["domains"]["underwater"] == pytest.approx({"sequences": 4, "eligible": 4, "frames": 110,
                                                             "sample_share": 0.5})
    assert report["domains"]["open-air"]["sample_share"] == pytest.approx(0.5)
    assert headline(report) == "open-air : underwater = 1.0 : 1 (expected per epoch)"


def test_class_balance_per_domain(manifest: Manifest) -> None:
    classes = balance_report(manifest)["classes"]
    under = classes["underwater"]
    assert under["classes"] == 2 and under["max_min_ratio"] == pytest.approx(3.0)
    assert under["effective_classes"] == pytest.approx(math.exp(-(0.25 * math.log(0.25) + 0.75 * math.log(0.75))))
    assert [(t["class"], t["share"], t["domain_share"]) for t in under["top"]] == [
        ("goldfish", pytest.approx(0.375), pytest.approx(0.75)), ("shark", pytest.approx(0.125), pytest.approx(0.25))]
    assert classes["open-air"]["max_min_ratio"] == pytest.approx(2.0)
    assert [t["class"] for t in balance_report(manifest, top=1)["classes"]["open-air"]["top"]] == ["cat"]


def test_weights_change_the_headline(manifest: Manifest) -> None:
    tripled = balance_report(manifest, {"sea": 3})
    assert tripled["domains"]["underwater"]["sample_share"] == pytest.approx(0.75)
    assert tripled["summary"]["open_air_per_underwater"] == pytest.approx(1 / 3)
    assert headline(tripled) == "open-air : underwater = 0.33 : 1 (expected per epoch)"
    dropped = balance_report(manifest, {"sea": 0})
    assert dropped["sources"]["sea"]["sample_share"] == 0.0 and dropped["sources"]["sea"]["weight"] == 0.0
    assert "no underwater draws" in headline(dropped)
    by_domain = balance_report(manifest, {"open-air": 9}, group_by="domain")
    assert by_domain["domains"]["open-air"]["sample_share"] == pytest.approx(0.9)
    assert by_domain["sources"]["open"]["weight"] is None


def test_parse_weights() -> None:
    assert parse_weights("lasot=1, ruod = 2.5,open-air=0") == {"lasot": 1.0, "ruod": 2.5, "open-air": 0.0}
    for bad, token in (("lasot=1,ruod", "'ruod'"), ("lasot=x", "'lasot=x'"), ("a=-1", "'a=-1'"), ("=2", "'=2'"),
                       ("a=1,,b=2", "''"), ("a=nan", "'a=nan'")):
        with pytest.raises(SamplingError, match=f"bad weight {token}"):
            parse_weights(bad)
    with pytest.raises(SamplingError, match="twice"):
        parse_weights("a=1,a=2")


def test_compare_with_a_spec_weights_string_and_manifest(manifest: Manifest, tmp_path: Path) -> None:
    spec = write_spec(tmp_path / "recipe.toml", textwrap.dedent("""
        [[sources]]
        kind = "lasot"
        name = "sea"
        root = "nowhere"
        weight = 3
        [[sources]]
        kind = "ruod"
        name = "ruod"
        root = "nowhere"
        """), name="uoht-like")
    recipe = recipe_for(manifest, str(spec))
    assert recipe.label == "uoht-like"
    assert recipe.report["sources"]["open"]["weight"] == 0.0 and recipe.report["sources"]["sea"]["sample_share"] == 1
    assert any("ruod" in note and "not in this manifest" in note for note in recipe.notes)
    assert any("open" in note and "weight 0" in note for note in recipe.notes)
    weights = recipe_for(manifest, "sea=3")
    assert weights.report["domains"]["underwater"]["sample_share"] == pytest.approx(0.75) and not weights.notes
    other = recipe_for(manifest, str(_build(tmp_path, sea_weight=4, name="other").root))
    assert other.label == "other" and other.report["domains"]["underwater"]["sample_share"] == pytest.approx(0.8)


def test_plot_is_a_readable_png(manifest: Manifest, tmp_path: Path) -> None:
    from matplotlib.image import imread

    one = plot_balance([Recipe("ostrack", balance_report(manifest))], tmp_path / "one.png")
    two = plot_balance([Recipe("ostrack", balance_report(manifest)), recipe_for(manifest, "sea=3")],
                       tmp_path / "two.png")
    assert one.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    image_one, image_two = imread(one), imread(two)
    assert image_one.ndim == 3 and image_two.shape[1] > 1.5 * image_one.shape[1]  # side by side
    assert image_one.std() > 0  # not a blank canvas


def test_cli_stats_balance_json_and_plot(manifest: Manifest, tmp_path: Path) -> None:
    runner = CliRunner()
    out_json, out_png = tmp_path / "balance.json", tmp_path / "balance.png"
    result = runner.invoke(app, ["stats", str(manifest.root), "--balance", "--weights", "sea=3", "--json",
                                 str(out_json), "--plot", str(out_png), "--compare", "sea=1"],
                           env={"COLUMNS": "200"})
    assert result.exit_code == 0, result.output
    assert "open-air : underwater = 0.33 : 1 (expected per epoch)" in result.output
    assert "open-air : underwater = 1.0 : 1 (expected per epoch)" in result.output  # the --compare recipe
    assert "75.00 %" in result.output and "110" in result.output
    payload = json.loads(out_json.read_text())
    assert {"sources", "domains", "classes"} <= set(payload)
    assert set(payload["sources"]["sea"]) >= {"sequences", "frames", "weight", "sample_share", "underwater_share"}
    assert set(payload["domains"]["underwater"]) >= {"sample_share", "sequences", "frames"}
    assert payload["sources"]["sea"]["sample_share"] == pytest.approx(0.75)
    assert payload["compare"]["domains"]["underwater"]["sample_share"] == pytest.approx(0.5)
    assert out_png.read_bytes()[:4] == b"\x89PNG"
    plain = runner.invoke(app, ["stats", str(manifest.root)], env={"COLUMNS": "200"})
    assert plain.exit_code == 0 and "share of draws" not in plain.output and "sea" in plain.output


@pytest.mark.parametrize(("args", "message"), [
    (["--weights", "sea=lots"], "bad weight 'sea=lots'"),
    (["--weights", "ruod=2"], "unknown source 'ruod'"),
    (["--group-by", "kind"], "--group-by 'kind'"),
    (["--compare", "sea"], "--compare 'sea': no such manifest folder or spec file"),
    (["--compare", "sea=x"], "bad weight 'sea=x'"),
])
def test_cli_errors_are_one_line_exit_2(manifest: Manifest, args: list[str], message: str) -> None:
    result = CliRunner().invoke(app, ["stats", str(manifest.root), "--balance", *args], env={"COLUMNS": "300"})
    assert result.exit_code == 2
    assert message in result.output and "Traceback" not in result.output
    assert len(result.output.strip().splitlines()) == 1, result.output


def test_sources_without_classes_are_unlabelled_not_a_class(tmp_path: Path) -> None:
    from uoht_data.layouts import write_trackingnet_sequence

    _write(tmp_path / "O", OPEN)
    for name in ("seq_a", "seq_b"):
        write_trackingnet_sequence(tmp_path / "TN", "TRAIN_0", name, np.tile([5, 5, 10, 10], (30, 1)))
    spec = write_spec(tmp_path / "s.toml", textwrap.dedent("""
        [[sources]]
        kind = "lasot"
        name = "open"
        root = "O"
        split = "all"
        verify_images = false
        [[sources]]
        kind = "trackingnet"
        name = "tn"
        root = "TN"
        split = "TRAIN_0"
        verify_images = false
        """))
    build_manifest(load_spec(spec), tmp_path / "m")
    report = balance_report(load_manifest(tmp_path / "m"))
    assert report["sources"]["tn"]["classes"] == 0 and report["sources"]["tn"]["unlabelled_sequences"] == 2
    open_air = report["classes"]["open-air"]
    assert open_air["classes"] == 2  # cat and dog; TrackingNet's unlabelled rows are not a third class
    assert open_air["unlabelled_share"] == pytest.approx(0.5)
    entropy = -(2 / 3 * math.log(2 / 3) + 1 / 3 * math.log(1 / 3))  # cat 2/3, dog 1/3 of the labelled draws
    assert open_air["effective_classes"] == pytest.approx(math.exp(entropy))
    assert {t["class"] for t in open_air["top"]} == {"cat", "dog"}
    shown = CliRunner().invoke(app, ["stats", str(tmp_path / "m")], env={"COLUMNS": "200"}).stdout
    assert next(line for line in shown.splitlines() if line.strip().startswith("tn")).split()[5] == "unlabelled"


@pytest.mark.parametrize("flag", [["--weights", "open=1,sea=3"], ["--group-by", "domain"]])
def test_balance_flags_imply_balance(manifest: Manifest, flag: list[str]) -> None:
    result = CliRunner().invoke(app, ["stats", str(manifest.root), *flag], env={"COLUMNS": "200"})
    assert result.exit_code == 0 and "open-air : underwater" in result.stdout and "class balance" in result.stdout
    if flag[0] == "--weights":
        assert "open-air : underwater = 0.33 : 1" in result.stdout  # the override is applied, not ignored


def test_balance_plot_labels_use_the_tables_basis_and_its_rounding(manifest: Manifest) -> None:
    from uoht_data.balance import balance_figure

    report = balance_report(manifest, {"open": 2.0, "sea": 1.0})
    figure = balance_figure([Recipe("r", report)])
    texts = [t.get_text() for t in figure.axes[0].texts]
    assert "33.3% (100% of it uw)" in [t.strip() for t in texts]  # a source's underwater share of its own draws
    assert figure.axes[0].get_title() == "r\n" + report["summary"]["headline"].split(" (")[0]
    assert report["summary"]["headline"].startswith("open-air : underwater = 2.0 : 1")
