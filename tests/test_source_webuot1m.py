"""WebUOT-1M reader: frames from imgs/ or straight from the clip's .mp4, the stray first frame never read, frame
count against box count, 23 attributes and language as sequence columns, hostile input."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import one_source_spec
from typer.testing import CliRunner

from uoht_cli.app import app
from uoht_data.images import read_image
from uoht_data.manifest.build import build_manifest
from uoht_data.manifest.load import load_manifest
from uoht_data.sources import ScanOptions, scan
from uoht_data.sources.webuot1m import ATTRIBUTES
from uoht_data.spec import SourceSpec, load_spec

CODES = [1, 0, 1, 0, 2, 1, 0, 0, 1, 0, 0, 1, 0, 1, 0, 0, 1, 1, 0, 2, 11, 15, 1]  # scene 11 = lake, colour 15


def _boxes(n: int) -> np.ndarray:
    return np.array([[4 + i, 3, 10, 8] for i in range(n)], dtype=float)


def _level(k: int) -> int:
    return 20 + 40 * (k % 6)  # frame k's grey level, far enough apart to survive MPEG-4 compression


def write_clip(root: Path, clip: str, boxes: np.ndarray, frames: int | None = None, imgs: bool = False,
               video: bool = True, split: str = "Train", codes: list[int] | None = None,
               language: bytes = b"a yellow fish swimming near the coral\n") -> Path:
    """`<root>/<split>/<clip>/` as the release and Videos2Frames.py leave it: the .mp4 (`frames` frames, default
    one per box), the stray 00000001.jpg with a red box drawn, and imgs/%08d.jpg when `imgs`."""
    folder = root / split / clip
    folder.mkdir(parents=True)
    np.savetxt(folder / "groundtruth_rect.txt", boxes, fmt="%d", delimiter=",")
    (folder / "absent.txt").write_text("\n".join("0" for _ in boxes) + "\n")
    (folder / "attributes.txt").write_text(",".join(map(str, CODES if codes is None else codes)) + "\n")
    (folder / "language.txt").write_bytes(language)
    count = len(boxes) if frames is None else frames
    images = [np.full((24, 32, 3), _level(k), np.uint8) for k in range(count)]
    if video:
        writer = cv2.VideoWriter(str(folder / f"{clip}.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 25, (32, 24))
        for image in images:
            writer.write(image)
        writer.release()
    stray = images[0].copy() if images else np.zeros((24, 32, 3), np.uint8)
    cv2.rectangle(stray, (4, 3), (14, 11), (0, 0, 255), 2)
    cv2.imwrite(str(folder / "00000001.jpg"), stray)
    if imgs:
        (folder / "imgs").mkdir()
        for k, image in enumerate(images):
            cv2.imwrite(str(folder / "imgs" / f"{k + 1:08d}.jpg"), image)
    return folder


def _scan(root: Path, split: str = "train", verify: bool = False):
    return scan(SourceSpec(kind="webuot1m", name="webuot", root=root, split=split, verify_images=verify),
                ScanOptions())


def test_imgs_clip_boxes_absent_frames_attributes_and_language(tmp_path: Path) -> None:
    root = tmp_path / "WebUOT-1M"
    boxes = _boxes(5)
    boxes[3] = 0  # 0,0,0,0: absent
    write_clip(root, "WebUOT-1M_Train_000001", boxes, imgs=True)
    result = _scan(root)
    seqs = result.sequences
    assert seqs.column("path_template").to_pylist() == ["Train/WebUOT-1M_Train_000001/imgs/{frame:08d}.jpg"]
    assert seqs.column("frame_base").to_pylist() == [1] and seqs.column("split").to_pylist() == ["train"]
    assert result.frames.column("visible").to_pylist() == [True, True, True, False, True]
    assert result.frames.column("x").to_pylist() == [4, 5, 6, 0, 8]
    attributes = dict(seqs.column("attributes")[0].as_py())
    assert list(attributes) == [name for name, _ in ATTRIBUTES] and len(attributes) == 23
    assert attributes["low_resolution"] == 1 and attributes["target_size"] == 2
    assert attributes["underwater_scene"] == 11 and attributes["water_color"] == 15 and attributes["view"] == 1
    assert seqs.column("language").to_pylist() == ["a yellow fish swimming near the coral"]
    assert result.rejects == []


def test_mp4_clip_frames_decode_from_the_video_not_the_stray_jpg(tmp_path: Path) -> None:
    root = tmp_path / "WebUOT-1M"
    folder = write_clip(root, "WebUOT-1M_Train_000002", _boxes(4))
    spec = one_source_spec(tmp_path, "webuot1m", root, verify_images=True)
    build_manifest(load_spec(spec), tmp_path / "m")
    m = load_manifest(tmp_path / "m")
    assert m.column("path_template").tolist() == ["Train/WebUOT-1M_Train_000002/WebUOT-1M_Train_000002.mp4#{frame}"]
    assert (m.column("width")[0], m.column("height")[0]) == (32, 24)
    assert m.column("domain").tolist() == ["underwater"]
    for k in range(4):
        path = m.frame_path(0, k)
        assert path == folder / f"WebUOT-1M_Train_000002.mp4#{k}"
        image = read_image(path)
        assert image.shape == (24, 32, 3) and abs(float(image.mean()) - _level(k)) < 8
    stray = read_image(folder / "00000001.jpg")
    assert stray[:, :, 2].max() > 200  # the red box drawn on the stray frame ...
    assert read_image(m.frame_path(0, 0))[:, :, 2].max() < _level(0) + 20  # ... is not on frame 0
    assert m.sequences.column("attributes")[0].as_py()[20] == ("underwater_scene", 11)


def test_imgs_and_video_give_the_same_frames(tmp_path: Path) -> None:
    root = tmp_path / "WebUOT-1M"
    folder = write_clip(root, "clip", _boxes(3), imgs=True)
    from_imgs = _scan(root)
    (folder / "imgs").rename(folder / "imgs-moved")
    from_video = _scan(root)
    assert from_imgs.frames.column("x").to_pylist() == from_video.frames.column("x").to_pylist()
    assert from_video.sequences.column("frame_base").to_pylist() == [0]


def test_ground_truth_one_line_shorter_than_the_video_is_a_reject(tmp_path: Path) -> None:
    root = tmp_path / "WebUOT-1M"
    write_clip(root, "good", _boxes(3))
    folder = write_clip(root, "short", _boxes(4), frames=5)
    result = _scan(root)
    assert result.sequences.column("sequence").to_pylist() == ["good"]
    (reject,) = result.rejects
    assert (reject.sequence, reject.path) == ("short", str(folder / "short.mp4"))
    assert reject.reason == "5 frames in the video for 4 boxes in groundtruth_rect.txt"


def test_imgs_count_differing_from_boxes_is_a_reject(tmp_path: Path) -> None:
    root = tmp_path / "WebUOT-1M"
    folder = write_clip(root, "clip", _boxes(3), frames=4, imgs=True)
    (reject,) = _scan(root).rejects
    assert reject.reason == "3 boxes for 4 frames in imgs/" and reject.path == str(folder / "groundtruth_rect.txt")


@pytest.mark.parametrize(("damage", "reason"), [
    (lambda p: p.write_bytes(b"not a video at all" * 4), "not an MP4 (no ftyp box at its start)"),
    (lambda p: p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 2]), "runs past the end of the file"),
    (lambda p: p.unlink(), "neither imgs/ nor clip.mp4 in the clip folder"),
    (lambda p: p.write_bytes(b""), "no moov box in the MP4"),
])
def test_corrupt_truncated_or_missing_video_is_one_reject(tmp_path: Path, capfd: pytest.CaptureFixture[str],
                                                           damage, reason: str) -> None:
    root = tmp_path / "WebUOT-1M"
    folder = write_clip(root, "clip", _boxes(3))
    damage(folder / "clip.mp4")
    result = _scan(root, verify=True)
    (reject,) = result.rejects
    assert reason in reject.reason and reject.path == str(folder / "clip.mp4")
    assert capfd.readouterr().err == ""  # FFmpeg never got to print its own warnings


def test_zero_frame_video_is_a_reject(tmp_path: Path) -> None:
    root = tmp_path / "WebUOT-1M"
    folder = write_clip(root, "clip", _boxes(2), frames=0)
    (reject,) = _scan(root).rejects
    assert reject.path == str(folder / "clip.mp4") and reject.reason in (
        "no video track in the MP4", "0 frames in the video for 2 boxes in groundtruth_rect.txt")


@pytest.mark.parametrize(("content", "line", "reason"), [
    (b"1,2,3,4\nnan,2,3,4\n", 2, "not a decimal number 'nan'"),
    (b"1,2,3,4\n1e39,2,3,4\n", 2, "not finite as float32"),
    (b"1,2,3,4\n1,2\x00,3,4\n", 2, "not a decimal number"),
    (b"1,2,3,4\n1,2,3", 2, "expected 4 fields"),
])
def test_hostile_box_files_are_one_reject(tmp_path: Path, content: bytes, line: int, reason: str) -> None:
    root = tmp_path / "WebUOT-1M"
    folder = write_clip(root, "clip", _boxes(2), video=False)
    (folder / "groundtruth_rect.txt").write_bytes(content)
    (reject,) = _scan(root).rejects
    assert (reject.path, reject.line) == (str(folder / "groundtruth_rect.txt"), line) and reason in reject.reason


def test_bad_attribute_and_language_files_keep_the_clip(tmp_path: Path) -> None:
    root = tmp_path / "WebUOT-1M"
    write_clip(root, "a", _boxes(2), codes=[1] * 22)
    write_clip(root, "b", _boxes(2), codes=[*CODES[:22], "x"], language=b"\xff\xfe bad")
    write_clip(root, "c", _boxes(2), language=b"with a NUL\x00 byte")
    result = _scan(root)
    assert result.sequences.column("sequence").to_pylist() == ["a", "b", "c"]
    assert result.sequences.column("attributes").to_pylist()[:2] == [None, None]
    assert result.sequences.column("language").to_pylist() == ["a yellow fish swimming near the coral", None, None]
    reasons = [r.reason for r in result.rejects]
    assert reasons == ["22 attribute codes, expected 23; kept, no attributes",
                       "attribute 23 is not a small integer: 'x'; kept, no attributes",
                       "language file is not UTF-8 (byte 0); kept, no language",
                       "language file holds a NUL byte; kept, no language"]


def test_non_utf8_clip_names_and_folders_without_boxes_are_rejects(tmp_path: Path) -> None:
    root = tmp_path / "WebUOT-1M"
    write_clip(root, "clip", _boxes(2))
    os.mkdir(os.fsencode(root / "Train") + b"/bad\xff")
    (root / "Train" / "empty").mkdir()
    reasons = sorted(r.reason for r in _scan(root).rejects)
    assert reasons == ["clip folder name is not UTF-8", "no groundtruth_rect.txt in the clip folder"]


def test_test_split_and_a_missing_split_folder(tmp_path: Path) -> None:
    root = tmp_path / "WebUOT-1M"
    write_clip(root, "WebUOT-1M_Test_000001", _boxes(2), split="Test")
    assert _scan(root, "test").sequences.column("split").to_pylist() == ["test"]
    result = CliRunner().invoke(app, ["build-manifest", str(one_source_spec(tmp_path, "webuot1m", root)),
                                      "--out", str(tmp_path / "m")])
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert "no Train/ folder under the WebUOT-1M root" in " ".join(result.output.split())


def test_probe_never_raises_on_damaged_headers(tmp_path: Path) -> None:
    from uoht_data.video import probe

    folder = write_clip(tmp_path, "clip", _boxes(6))
    data = (folder / "clip.mp4").read_bytes()
    rng = np.random.default_rng(0)
    damaged = tmp_path / "damaged.mp4"
    for _ in range(300):
        mutated = bytearray(data)
        for position in rng.integers(0, len(data), size=int(rng.integers(1, 6))):
            mutated[position] = int(rng.integers(256))
        damaged.write_bytes(bytes(mutated[: int(rng.integers(8, len(data) + 1))]))
        info = probe(damaged)
        assert info.frames >= 0 and (info.problem is None or isinstance(info.problem, str))


def test_a_clip_under_a_non_utf8_root_decodes_without_a_crash(tmp_path: Path) -> None:
    """OpenCV's VideoCapture crashes (SIGSEGV) on a name that is not UTF-8; `video` opens such a clip by its file
    descriptor, so its frames decode as under any other root (run in a child, so a crash fails the test, not pytest)."""
    folder = write_clip(tmp_path / "clips", "clip", _boxes(3))
    hostile = tmp_path / "clips \udcff"
    os.rename(tmp_path / "clips", hostile)
    video = hostile / folder.relative_to(tmp_path / "clips") / "clip.mp4"
    child = subprocess.run([sys.executable, "-c", textwrap.dedent("""
        import os, sys
        from pathlib import Path
        from uoht_data.images import read_image
        image = read_image(Path(os.fsdecode(sys.argv[1]) + "#2"))
        print(image.shape, int(image.mean()))
        """), os.fsencode(video)], capture_output=True, text=True)
    assert child.returncode == 0, child.stderr
    shape, mean = child.stdout.rsplit(" ", 1)
    assert shape == "(24, 32, 3)" and abs(int(mean) - _level(2)) < 8


def test_a_fifo_or_a_device_named_as_the_clip_is_one_reject_not_a_hang(tmp_path: Path) -> None:
    import subprocess
    import sys

    root = tmp_path / "WebUOT-1M"
    for clip in ("fifo", "device"):
        folder = write_clip(root, clip, _boxes(2))
        (folder / f"{clip}.mp4").unlink()
    os.mkfifo(root / "Train" / "fifo" / "fifo.mp4")
    os.symlink("/dev/zero", root / "Train" / "device" / "device.mp4")
    code = ("import sys; from pathlib import Path; from uoht_data.sources import ScanOptions, scan; "
            "from uoht_data.spec import SourceSpec; "
            "result = scan(SourceSpec(kind='webuot1m', name='w', root=Path(sys.argv[1]), split='train', "
            "verify_images=False), ScanOptions()); print(len(result.sequences)); "
            "[print(r.path, '|', r.reason) for r in result.rejects]")
    done = subprocess.run([sys.executable, "-c", code, str(root)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    count, *rejects = done.stdout.splitlines()
    assert count == "0" and len(rejects) == 2
    assert rejects[0].startswith(f"{root / 'Train' / 'device' / 'device.mp4'} | no moov box in the MP4")
    assert rejects[1].startswith(f"{root / 'Train' / 'fifo' / 'fifo.mp4'} | cannot read the video: Illegal seek")


def test_a_clip_whose_boxes_or_frames_fail_names_no_metadata_file(tmp_path: Path) -> None:
    """The metadata files are read beside the box parse, but a clip rejected for its boxes or its frames is one
    reject, as when it was read clip by clip: its bad attribute and language files are never named."""
    root = tmp_path / "WebUOT-1M"
    bad_boxes = write_clip(root, "a-bad-boxes", _boxes(2), codes=[1] * 3, language=b"\xff")
    (bad_boxes / "groundtruth_rect.txt").write_bytes(b"1,2,3,4\n1,2,x,4\n")
    write_clip(root, "b-short-video", _boxes(3), frames=2, codes=["y"], language=b"NUL\x00")
    fifo = write_clip(root, "c-fifo-codes", _boxes(2))
    (fifo / "groundtruth_rect.txt").write_bytes(b"")
    (fifo / "attributes.txt").unlink()
    os.mkfifo(fifo / "attributes.txt")
    write_clip(root, "d-good", _boxes(2), codes=[1] * 3)
    result = _scan(root)
    assert result.sequences.column("sequence").to_pylist() == ["d-good"]
    assert [(Path(r.path).relative_to(root).as_posix(), r.line, r.reason) for r in result.rejects] == [
        ("Train/a-bad-boxes/groundtruth_rect.txt", 2, "not a decimal number 'x' in line '1,2,x,4'"),
        ("Train/b-short-video/b-short-video.mp4", None, "2 frames in the video for 3 boxes in groundtruth_rect.txt"),
        ("Train/c-fifo-codes/groundtruth_rect.txt", None, "empty box file"),
        ("Train/d-good/attributes.txt", None, "3 attribute codes, expected 23; kept, no attributes")]


@pytest.mark.parametrize("largesize", [False, True])
def test_probe_reads_a_moov_past_the_first_read(tmp_path: Path, largesize: bool) -> None:
    """A clip whose mdat is larger than the probe's first read (64 KB), its size in 32 or 64 bits: the moov is read
    where the box sizes say, and the frame count is the same as the unpadded clip's."""
    import struct

    from uoht_data.video import probe

    folder = write_clip(tmp_path, "clip", _boxes(7))
    path = folder / "clip.mp4"
    data = path.read_bytes()
    at = data.find(b"mdat") - 4
    size = struct.unpack_from(">I", data, at)[0]
    body = data[at + 8:at + size] + bytes(100_000)
    header = struct.pack(">I4sQ", 1, b"mdat", len(body) + 16) if largesize else struct.pack(">I4s", len(body) + 8,
                                                                                              b"mdat")
    path.write_bytes(data[:at] + header + body + data[at + size:])
    assert probe(path).frames == 7 and probe(path).problem is None
    path.write_bytes(path.read_bytes()[:-10])
    assert "runs past the end of the file" in probe(path).problem
