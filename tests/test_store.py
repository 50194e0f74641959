"""The packed frame store: every frame of the six fixture sources (and a WebUOT-1M clip) round-trips byte for byte
under every engine, pixel for pixel with `--restarts` (JPEGs laid out for region decode), `--max-side` re-encodes
and records the scale, and hostile names stay values."""

import io
import json
import os
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from PIL import Image
from typer.testing import CliRunner

from uoht_cli.app import app
from uoht_data.errors import ImageError, StoreError
from uoht_data.images import decode_image, decode_image_bytes
from uoht_data.jpeg_region import turbojpeg
from uoht_data.jpeg_restart import restart_layout
from uoht_data.layouts import (
    write_coco_dataset,
    write_got10k_list,
    write_got10k_sequence,
    write_lasot_sequence,
    write_trackingnet_sequence,
)
from uoht_data.manifest.build import build_manifest
from uoht_data.manifest.load import Manifest, load_manifest
from uoht_data.spec import parse_spec
from uoht_data.store import FrameStore, pack_store
from uoht_data.store import format as layout
from uoht_data.store._crc import crc32
from uoht_data.video import read_video_frame

HOSTILE = ["0.jpg", "a b [1] {x}.png", "ü%d {{y}} .jpg"]  # spaces, brackets, braces (single and doubled), %


def _pixels(seed: int, shape: tuple[int, int] = (48, 64)) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 255, (*shape, 3), dtype=np.uint8)


def _clip(root: Path, clip: str, frames: int) -> None:
    """A WebUOT-1M clip: the .mp4 only (frames read from the video), grey levels far apart per frame."""
    folder = root / "Train" / clip
    folder.mkdir(parents=True)
    np.savetxt(folder / "groundtruth_rect.txt", np.array([[4 + i, 3, 10, 8] for i in range(frames)]), fmt="%d",
               delimiter=",")
    (folder / "absent.txt").write_text("0\n" * frames)
    (folder / "attributes.txt").write_text(",".join(["0"] * 23) + "\n")
    writer = cv2.VideoWriter(str(folder / f"{clip}.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 25, (32, 24))
    for k in range(frames):
        writer.write(np.full((24, 32, 3), 20 + 40 * k, np.uint8))
    writer.release()


def write_sources(root: Path, shape: tuple[int, int] = (48, 64)) -> list[dict]:
    """LaSOT, GOT-10k, TrackingNet, COCO, RUOD and FishExtend with every frame's file (a PNG and hostile names in
    the COCO-format sets), and a WebUOT-1M clip read from its .mp4."""
    boxes = np.tile(np.array([[4, 5, 20, 16]], float), (5, 1))
    for k in range(2):
        write_lasot_sequence(root / "lasot", f"fish-{k + 1}", boxes, images=[_pixels(10 * k + i, shape)
                                                                             for i in range(5)])
        write_got10k_sequence(root / "got10k", "train", f"GOT-10k_Train_{k + 1:06d}", boxes,
                              meta={"object_class": "fish"}, images=[_pixels(100 + 10 * k + i, shape)
                                                                     for i in range(5)])
        write_trackingnet_sequence(root / "trackingnet", "TRAIN_0", f"seq {k}", boxes[:4],
                                   images=[_pixels(200 + 10 * k + i, shape) for i in range(4)])
    write_got10k_list(root / "got10k", "train", ["GOT-10k_Train_000001", "GOT-10k_Train_000002"])
    for n, (kind, folder, annotations) in enumerate((
            ("coco", "train2017", "annotations/instances_train2017.json"),
            ("ruod", "RUOD_pic/train", "RUOD_ANN/instances_train.json"),
            ("fishextend", "images", "annotations/train.json"))):
        images = {name: _pixels(300 + 10 * n + i, shape) for i, name in enumerate(HOSTILE)}
        anns = [{"file_name": name, "bbox": [2, 3, 20, 16], "category_id": 1} for name in HOSTILE]
        write_coco_dataset(root / kind, annotations, folder, images, anns, [{"id": 1, "name": "fish"}],
                           extra={"type": "instances"} if kind == "ruod" else None)
    _clip(root / "webuot", "WebUOT-1M_Train_000001", 6)
    return [{"kind": "lasot", "name": "lasot", "root": str(root / "lasot"), "split": "all"},
            {"kind": "got10k", "name": "got10k", "root": str(root / "got10k")},
            {"kind": "trackingnet", "name": "trackingnet", "root": str(root / "trackingnet")},
            {"kind": "coco", "name": "coco", "root": str(root / "coco")},
            {"kind": "ruod", "name": "ruod", "root": str(root / "ruod")},
            {"kind": "fishextend", "name": "fishextend", "root": str(root / "fishextend")},
            {"kind": "webuot1m", "name": "webuot", "root": str(root / "webuot"), "split": "train"}]


def build(tmp_path: Path, sources: list[dict], name: str = "manifest") -> Manifest:
    spec = parse_spec({"name": "t", "seed": 0, "sources": sources}, tmp_path / "spec.toml")
    result = build_manifest(spec, tmp_path / name)
    assert result.rejects.num_rows == 0, result.rejects.to_pylist()
    return load_manifest(tmp_path / name)


def frames_of(manifest: Manifest) -> list[tuple[int, int]]:
    return [(row, frame) for row in range(len(manifest)) for frame in range(int(manifest.column("num_frames")[row]))]


def assert_round_trip(store: FrameStore, manifest: Manifest) -> None:
    """Every image file's bytes come back byte for byte; a video frame as a JPEG of the decoded frame."""
    for row, frame in frames_of(manifest):
        path = manifest.frame_path(row, frame)
        got = store.frame_bytes(row, frame)
        if manifest.column("source")[row] == "webuot":
            decoded = cv2.imdecode(got, cv2.IMREAD_COLOR)
            video, index = str(path).rsplit("#", 1)
            expected = read_video_frame(Path(video), int(index))
            assert decoded.shape == expected.shape and np.abs(decoded.astype(int) - expected).mean() < 2
        else:
            assert bytes(got) == path.read_bytes(), path
        assert store.frame_size(row, frame) == (64, 48) if manifest.column("source")[row] != "webuot" else (32, 24)
        assert store.scale(row) == 1.0


def assert_same_pixels(store: FrameStore, manifest: Manifest) -> None:
    """A `--restarts` store: every JPEG frame has restart intervals of at most 8 MCUs and decodes to its source's
    pixels (a file's, or the clip frame's JPEG at quality 90 as a byte-copy store holds it); a PNG is its bytes."""
    for row, frame in frames_of(manifest):
        path = manifest.frame_path(row, frame)
        got = store.frame_bytes(row, frame)
        if manifest.column("source")[row] == "webuot":
            video, index = str(path).rsplit("#", 1)
            source = cv2.imencode(".jpg", read_video_frame(Path(video), int(index)), [cv2.IMWRITE_JPEG_QUALITY, 90])[1]
        else:
            source = np.fromfile(path, np.uint8)
        if path.suffix == ".png":
            assert bytes(got) == source.tobytes(), path
            continue
        layout_found = restart_layout(got)
        assert layout_found is not None and layout_found.interval <= 8, path
        np.testing.assert_array_equal(cv2.imdecode(got, cv2.IMREAD_UNCHANGED),
                                      cv2.imdecode(source, cv2.IMREAD_UNCHANGED), err_msg=str(path))


needs_turbojpeg = pytest.mark.skipif(turbojpeg() is None, reason="no TurboJPEG 3 library: with_restarts copies none")


@pytest.fixture
def manifest(tmp_path: Path) -> Manifest:
    return build(tmp_path, write_sources(tmp_path / "data"))


@pytest.mark.parametrize("workers", [1, 2])
def test_every_frame_of_every_source_round_trips(tmp_path: Path, manifest: Manifest, workers: int) -> None:
    report = pack_store(manifest.root, tmp_path / "store", workers=workers)
    frames = frames_of(manifest)
    assert report.frames == len(frames) == 2 * 5 * 2 + 2 * 4 + 3 * 3 + 6
    assert report.copied == len(frames) - 6 and report.encoded == 6  # the clip's frames are encoded once
    assert report.shards == (1 if workers == 1 else 2)
    assert sorted(os.listdir(tmp_path / "store")) == ["index.parquet",
                                                      *(layout.shard_name(n) for n in range(report.shards)),
                                                      "store.json"]
    store = FrameStore.open(tmp_path / "store", manifest)
    assert len(store) == len(frames)
    assert_round_trip(store, manifest)
    offsets = store.index.column("offset").to_numpy()
    assert (offsets % layout.ALIGN == 0).all()


@needs_turbojpeg
def test_restarts_keep_every_frames_pixels_with_one_or_two_workers(tmp_path: Path, manifest: Manifest) -> None:
    reports = {w: pack_store(manifest.root, tmp_path / f"store{w}", workers=w, restarts=True) for w in (1, 2)}
    for workers, report in reports.items():
        # 34 JPEG files relaid, the 3 PNGs copied, the clip's 6 frames encoded (with restart markers by OpenCV)
        assert (report.copied, report.relaid, report.encoded, report.refused) == (3, 34, 6, 0)
        store = FrameStore.open(tmp_path / f"store{workers}", manifest)
        assert store.restarts
        assert store.info["options"]["restarts"] == {"interval": 8, "relaid": 34, "refused": 0}
        copied = store.index.column("copied").to_pylist()
        assert copied == [manifest.frame_path(r, f).suffix == ".png" for r, f in frames_of(manifest)]
        assert_same_pixels(store, manifest)
    one, two = (FrameStore.open(tmp_path / f"store{w}", manifest) for w in (1, 2))
    assert all(bytes(one.frame_bytes(r, f)) == bytes(two.frame_bytes(r, f)) for r, f in frames_of(manifest))
    assert not FrameStore.open(pack_store(manifest.root, tmp_path / "plain").out, manifest).restarts


@needs_turbojpeg
def test_restarts_copy_a_file_that_already_has_them_and_mark_re_encoded_frames(tmp_path: Path) -> None:
    root = tmp_path / "data"
    boxes = np.tile(np.array([[4, 5, 20, 16]], float), (2, 1))
    write_lasot_sequence(root / "lasot", "fish-1", boxes, images=[_pixels(1, (48, 64)), _pixels(2, (48, 64))])
    write_lasot_sequence(root / "lasot", "fish-2", boxes, images=[_pixels(3, (96, 128)), _pixels(4, (96, 128))])
    marked = cv2.imencode(".jpg", _pixels(5, (48, 64)), [cv2.IMWRITE_JPEG_RST_INTERVAL, 4])[1]
    marked.tofile(root / "lasot" / "fish" / "fish-1" / "img" / "00000001.jpg")
    manifest = build(tmp_path, [{"kind": "lasot", "name": "lasot", "root": str(root / "lasot"), "split": "all"}])
    report = pack_store(manifest.root, tmp_path / "store", max_side=64, restarts=True)
    assert (report.copied, report.relaid, report.encoded, report.refused) == (1, 1, 2, 0)
    store = FrameStore.open(tmp_path / "store", manifest)
    assert bytes(store.frame_bytes(0, 0)) == marked.tobytes()  # already laid out for region decode: as it is
    assert restart_layout(store.frame_bytes(0, 1)) is not None
    for frame in (0, 1):  # re-encoded at --max-side: markers written by OpenCV's encoder, the plain encode's pixels
        resized = store.frame_bytes(1, frame)
        assert restart_layout(resized) is not None and store.frame_size(1, frame) == (64, 48)
        small = cv2.resize(cv2.imread(str(manifest.frame_path(1, frame))), (64, 48), interpolation=cv2.INTER_AREA)
        plain = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, 90])[1]
        np.testing.assert_array_equal(cv2.imdecode(resized, cv2.IMREAD_COLOR), cv2.imdecode(plain, cv2.IMREAD_COLOR))


def _refused_jpegs() -> list[bytes]:
    """JPEGs `with_restarts` refuses: CMYK, progressive with its last scans missing (EOI present), cut short."""
    image = cv2.GaussianBlur(_pixels(7), (5, 5), 0)
    out = io.BytesIO()
    Image.fromarray(image).convert("CMYK").save(out, "JPEG", quality=88)
    progressive = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])[1].tobytes()
    second_scan = progressive.find(b"\xff\xda", progressive.find(b"\xff\xda") + 2)
    whole = cv2.imencode(".jpg", image)[1].tobytes()
    return [out.getvalue(), progressive[:second_scan] + b"\xff\xd9", whole[: len(whole) * 2 // 3]]


@needs_turbojpeg
def test_restarts_copy_the_files_they_refuse_as_they_are_and_they_read_as_from_disk(tmp_path: Path) -> None:
    root = tmp_path / "data"
    boxes = np.tile(np.array([[4, 5, 20, 16]], float), (4, 1))
    write_lasot_sequence(root / "lasot", "fish-1", boxes, images=[_pixels(k) for k in range(4)])
    folder = root / "lasot" / "fish" / "fish-1" / "img"
    hostile = _refused_jpegs()
    for k, data in enumerate(hostile):
        (folder / f"{k + 1:08d}.jpg").write_bytes(data)
    manifest = build(tmp_path, [{"kind": "lasot", "name": "lasot", "root": str(root / "lasot"), "split": "all"}])
    report = pack_store(manifest.root, tmp_path / "store", restarts=True)
    assert (report.copied, report.relaid, report.refused) == (3, 1, 3)
    store = FrameStore.open(tmp_path / "store", manifest)
    assert store.info["options"]["restarts"]["refused"] == 3
    for frame, data in enumerate(hostile):
        got = store.frame_bytes(0, frame)
        assert bytes(got) == data
        path = manifest.frame_path(0, frame)
        try:
            expected = decode_image(path)
        except ImageError as exc:  # the truncated file: the same error, naming the same file
            assert frame == 2
            with pytest.raises(ImageError, match="truncated or corrupt") as caught:
                decode_image_bytes(got, path)
            assert str(caught.value) == str(exc)
        else:
            assert frame < 2
            np.testing.assert_array_equal(decode_image_bytes(got, path), expected)


@pytest.mark.parametrize("restarts", [False, True])
def test_ray_engine_packs_the_same_frames(tmp_path: Path, manifest: Manifest, restarts: bool) -> None:
    ray = pytest.importorskip("ray")
    from uoht_data.manifest.ray_engine import local_temp_dir

    temp = local_temp_dir()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False,
             **({"_temp_dir": temp} if temp else {}))
    try:
        report = pack_store(manifest.root, tmp_path / "ray", workers=2, engine="ray", restarts=restarts)
    finally:
        ray.shutdown()
    local = pack_store(manifest.root, tmp_path / "local", workers=2, restarts=restarts)
    assert report.frames == local.frames and report.shards == local.shards and report.relaid == local.relaid
    for n in range(report.shards):
        name = layout.shard_name(n)
        assert (tmp_path / "ray" / name).read_bytes() == (tmp_path / "local" / name).read_bytes()
    (assert_same_pixels if restarts else assert_round_trip)(FrameStore.open(tmp_path / "ray", manifest), manifest)


def test_max_side_re_encodes_larger_frames_and_records_the_scale(tmp_path: Path) -> None:
    data = tmp_path / "data"
    write_lasot_sequence(data / "lasot", "fish-1", np.ones((3, 4)), images=[_pixels(k, (90, 160)) for k in range(3)])
    write_coco_dataset(data / "coco", "annotations/instances_train2017.json", "train2017",
                       {"big.png": _pixels(7, (40, 120)), "small.jpg": _pixels(8, (20, 30))},
                       [{"file_name": n, "bbox": [1, 1, 5, 5], "category_id": 1} for n in ("big.png", "small.jpg")],
                       [{"id": 1, "name": "fish"}])
    manifest = build(tmp_path, [{"kind": "lasot", "name": "lasot", "root": str(data / "lasot"), "split": "all"},
                                {"kind": "coco", "name": "coco", "root": str(data / "coco")}])
    report = pack_store(manifest.root, tmp_path / "store", max_side=64, quality=80)
    store = FrameStore.open(tmp_path / "store", manifest)
    assert report.encoded == 4 and report.copied == 1
    assert store.frame_size(0, 2) == (64, 36) and store.scale(0) == pytest.approx(0.4)
    decoded = cv2.imdecode(store.frame_bytes(0, 2), cv2.IMREAD_COLOR)
    assert decoded.shape == (36, 64, 3)
    reference = cv2.resize(_pixels(2, (90, 160)), (64, 36), interpolation=cv2.INTER_AREA)
    assert np.abs(decoded.astype(int) - reference).mean() < 40  # noise at quality 80: close, not equal
    big, small = 1, 2
    assert manifest.frame_path(big, 0).name == "big.png" and manifest.frame_path(small, 0).name == "small.jpg"
    assert bytes(store.frame_bytes(big, 0)[:8]) == b"\x89PNG\r\n\x1a\n"  # a PNG stays lossless
    assert np.array_equal(cv2.imdecode(store.frame_bytes(big, 0), cv2.IMREAD_COLOR),
                          cv2.resize(_pixels(7, (40, 120)), (64, 21), interpolation=cv2.INTER_AREA))
    assert store.frame_size(big, 0) == (64, 21) and store.scale(big) == pytest.approx(64 / 120)
    assert store.scale(small) == 1.0
    assert bytes(store.frame_bytes(small, 0)) == manifest.frame_path(small, 0).read_bytes()
    info = json.loads((tmp_path / "store" / "store.json").read_text())
    assert info["options"] == {"max_side": 64, "quality": 80, "restarts": None}


def test_hostile_names_non_utf8_roots_and_out(tmp_path: Path) -> None:
    """A source root and the store folder with non-UTF-8 bytes, spaces and braces; file names with brackets and
    braces (see HOSTILE): all values, never patterns, and the shards keep the store's own names. (The clip stays
    under a UTF-8 root: OpenCV opens no video by a non-UTF-8 path, see the next test.)"""
    sources = write_sources(tmp_path / "data")
    hostile_root = tmp_path / "data \udcff {0}"
    os.rename(tmp_path / "data", hostile_root)
    os.rename(hostile_root / "webuot", tmp_path / "clips [1] {frame}")
    sources = [{**s, "root": s["root"].replace(str(tmp_path / "data"), str(hostile_root))} for s in sources]
    sources[-1]["root"] = str(tmp_path / "clips [1] {frame}")
    manifest = build(tmp_path, sources)
    out = tmp_path / "store \udcfe [x] {frame}"
    pack_store(manifest.root, out, workers=2)
    assert_round_trip(FrameStore.open(out, manifest), manifest)
    assert all(name in ("index.parquet", "store.json") or layout.is_shard_name(name) for name in os.listdir(out))


def test_a_clip_under_a_non_utf8_root_is_one_error_not_a_crash(tmp_path: Path) -> None:
    _clip(tmp_path / "webuot", "WebUOT-1M_Train_000001", 3)
    root = tmp_path / "clips \udcff"
    os.rename(tmp_path / "webuot", root)
    manifest = build(tmp_path, [{"kind": "webuot1m", "name": "webuot", "root": str(root), "split": "train",
                                 "verify_images": False}])
    with pytest.raises(ImageError, match="not UTF-8") as caught:
        pack_store(manifest.root, tmp_path / "store")
    assert caught.value.path.name == "WebUOT-1M_Train_000001.mp4"


def test_cli_pack_prints_counts_and_size(tmp_path: Path, manifest: Manifest) -> None:
    done = CliRunner().invoke(app, ["pack", str(manifest.root), "--out", str(tmp_path / "store"), "--workers", "2"])
    assert done.exit_code == 0, done.output
    assert "43 frames (37 copied, 6 encoded) in 2 shards" in done.output
    assert f"wrote {tmp_path / 'store'}" in done.output
    assert_round_trip(FrameStore.open(tmp_path / "store", manifest), manifest)


@needs_turbojpeg
def test_cli_pack_restarts_prints_what_it_relaid_and_refused(tmp_path: Path, manifest: Manifest) -> None:
    done = CliRunner().invoke(app, ["pack", str(manifest.root), "--out", str(tmp_path / "store"), "--restarts"])
    assert done.exit_code == 0, done.output
    text = " ".join(done.output.split())
    assert "43 frames (3 copied, 34 relaid with restart markers, 6 encoded) in 1 shards" in text
    assert "restart markers refused by 0 JPEG frames (stored without them)" in text
    assert_same_pixels(FrameStore.open(tmp_path / "store", manifest), manifest)


def test_cli_pack_submission_is_still_its_own_command(tmp_path: Path) -> None:
    done = CliRunner().invoke(app, ["pack-submission", "--help"])
    assert done.exit_code == 0 and "--benchmark" in done.output
    done = CliRunner().invoke(app, ["pack", "--help"])
    assert done.exit_code == 0 and "--max-side" in done.output and "--benchmark" not in done.output


def test_missing_frame_is_one_error_naming_the_file_and_nothing_is_written(tmp_path: Path, manifest: Manifest
                                                                          ) -> None:
    gone = manifest.frame_path(1, 3)
    gone.unlink()
    with pytest.raises(ImageError, match="cannot read the frame") as caught:
        pack_store(manifest.root, tmp_path / "store", workers=2)
    assert caught.value.path == gone
    assert not (tmp_path / "store").exists()
    assert [p for p in tmp_path.iterdir() if p.name.startswith(".store.") and "lock" not in p.name] == []
    done = CliRunner().invoke(app, ["pack", str(manifest.root), "--out", str(tmp_path / "store")])
    assert done.exit_code == 2 and done.output.count("\n") == 1 and str(gone) in done.output


def test_frame_of_another_size_than_the_manifest_records_is_refused(tmp_path: Path) -> None:
    data = tmp_path / "data"
    write_lasot_sequence(data / "lasot", "fish-1", np.ones((3, 4)), images=[_pixels(k) for k in range(3)])
    manifest = build(tmp_path, [{"kind": "lasot", "name": "lasot", "root": str(data / "lasot"), "split": "all",
                                 "verify_images": True}])
    cv2.imwrite(str(manifest.frame_path(0, 2)), _pixels(9, (30, 30)))
    with pytest.raises(ImageError, match="30x30 but the manifest says 64x48"):
        pack_store(manifest.root, tmp_path / "store")


@pytest.mark.parametrize("where", ["manifest", "source", "same-as-source"])
def test_out_inside_the_manifest_or_a_source_root_is_refused(tmp_path: Path, manifest: Manifest, where: str) -> None:
    out = {"manifest": manifest.root / "store", "source": manifest.source_roots["lasot"] / "packed",
           "same-as-source": manifest.source_roots["coco"]}[where]
    done = CliRunner().invoke(app, ["pack", str(manifest.root), "--out", str(out)])
    assert done.exit_code == 2 and done.output.count("\n") == 1 and "lies inside" in done.output
    assert where == "same-as-source" or not out.exists()


def test_an_existing_folder_that_is_not_a_store_is_never_replaced(tmp_path: Path, manifest: Manifest) -> None:
    out = tmp_path / "mine"
    out.mkdir()
    (out / "store.json").write_text('{"format": "something else"}')
    (out / "notes.txt").write_text("keep me")
    done = CliRunner().invoke(app, ["pack", str(manifest.root), "--out", str(out)])
    assert done.exit_code == 2 and "not a uoht frame store" in done.output
    assert sorted(os.listdir(out)) == ["notes.txt", "store.json"] and (out / "notes.txt").read_text() == "keep me"
    pack_store(manifest.root, tmp_path / "store")
    (tmp_path / "store" / "extra.txt").write_text("mine")  # a store with a file of the user's in it
    with pytest.raises(StoreError, match="not the store's: extra.txt"):
        pack_store(manifest.root, tmp_path / "store")
    (tmp_path / "file").write_text("x")
    with pytest.raises(StoreError, match="not a folder"):
        pack_store(manifest.root, tmp_path / "file")


def test_a_store_is_replaced_and_a_reader_keeps_the_pack_it_opened(tmp_path: Path, manifest: Manifest) -> None:
    pack_store(manifest.root, tmp_path / "store", max_side=32)
    old = FrameStore.open(tmp_path / "store", manifest)
    before = bytes(old.frame_bytes(0, 0))
    pack_store(manifest.root, tmp_path / "store")
    assert bytes(old.frame_bytes(0, 0)) == before and old.frame_size(0, 0) == (32, 24)  # pinned to its pack
    new = FrameStore.open(tmp_path / "store", manifest)
    assert bytes(new.frame_bytes(0, 0)) == manifest.frame_path(0, 0).read_bytes()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".store.") and "lock" not in p.name] == []


def test_the_docs_reader_without_uoht_reads_a_frame(tmp_path: Path, manifest: Manifest) -> None:
    """docs/training.md's pyarrow-only reader, run as written, gives frame 0 of lasot/fish-1 byte for byte."""
    import re

    docs = (Path(__file__).resolve().parents[1] / "docs" / "training.md").read_text(encoding="utf-8")
    section = docs[docs.index("Without uoht (pyarrow only"):]
    [block] = re.findall(r"^```python\n(.*?)^```$", section, flags=re.S | re.M)[:1]
    pack_store(manifest.root, tmp_path / "store")
    scope: dict[str, object] = {"store": str(tmp_path / "store")}
    exec(compile(block, "docs/training.md", "exec"), scope)  # noqa: S102 - the doc's own code, run as a user would
    assert scope["data"] == manifest.frame_path(0, 0).read_bytes()


@pytest.mark.parametrize(("args", "expected"), [
    (["--quality", "0"], "--quality"), (["--max-side", "0"], "--max-side"), (["--workers", "0"], "--workers"),
    (["--engine", "spark"], "unknown pack engine 'spark'"), (["--out", ""], "--out is empty")])
def test_cli_bad_options_are_one_line_and_exit_2(tmp_path: Path, args: list[str], expected: str) -> None:
    command = ["pack", str(tmp_path / "m"), "--out", str(tmp_path / "store"), *args]
    if args[0] != "--engine":
        (tmp_path / "m").mkdir()
    done = CliRunner().invoke(app, command)
    assert done.exit_code == 2 and done.output.count("\n") == 1 and expected in done.output, done.output


def test_max_side_caps_the_frames_of_a_clip_too(tmp_path: Path) -> None:
    _clip(tmp_path / "webuot", "WebUOT-1M_Train_000001", 4)
    manifest = build(tmp_path, [{"kind": "webuot1m", "name": "webuot", "root": str(tmp_path / "webuot"),
                                 "split": "train"}])
    report = pack_store(manifest.root, tmp_path / "store", max_side=16, quality=95)
    store = FrameStore.open(tmp_path / "store", manifest)
    assert report.encoded == 4 and store.frame_size(0, 3) == (16, 12) and store.scale(0) == 0.5
    decoded = cv2.imdecode(store.frame_bytes(0, 3), cv2.IMREAD_COLOR)
    assert decoded.shape == (12, 16, 3) and abs(float(decoded.mean()) - (20 + 40 * 3)) < 4  # frame 3's grey level


READS = """
import sys
from uoht_data.manifest.load import load_manifest
from uoht_data.store import FrameStore

manifest = load_manifest(sys.argv[1])
store = FrameStore.open(sys.argv[2], manifest)
events = []
sys.addaudithook(lambda event, args: events.append(event) if event in ("open", "mmap.__new__") else None)
store.prefetch([(row, 0) for row in range(len(manifest))])
prefetched = len(events)
for row in range(len(manifest)):
    for frame in range(int(manifest.column("num_frames")[row])):
        store.frame_bytes(row, frame)
print(prefetched, events.count("open"), events.count("mmap.__new__"))
"""


def test_reads_open_no_file_and_map_each_shard_once(tmp_path: Path, manifest: Manifest) -> None:
    """Python's audit events of a prefetch, then every frame read, after `FrameStore.open`: the prefetch opens and
    maps nothing, the reads open no file and map each shard once."""
    import subprocess
    import sys

    report = pack_store(manifest.root, tmp_path / "store", workers=2)
    done = subprocess.run([sys.executable, "-c", READS, str(manifest.root), str(tmp_path / "store")],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["0", "0", str(report.shards)]


@given(st.binary(max_size=70_000), st.integers(0, 4095))
def test_the_fast_crc32_is_zlibs_on_a_mapped_view(data: bytes, skip: int) -> None:
    """Whichever CRC-32 `_crc` picks (ISA-L's when `isal` is installed) gives the value the index records (zlib's),
    on the read-only numpy view `frame_bytes` checks, at any offset."""
    view = np.frombuffer(data, dtype=np.uint8)[min(skip, len(data)):]
    assert crc32(view) == zlib.crc32(bytes(view))
