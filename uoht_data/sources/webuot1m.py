"""WebUOT-1M: `<root>/{Train,Test}/<clip>/` with `<clip>.mp4`, `groundtruth_rect.txt`, `absent.txt`,
`attributes.txt`, `language.txt`, and `imgs/00000001.jpg...` once the official `Videos2Frames.py` has run.

Layout as the dataset's README and `Videos2Frames.py` (983632847/Awesome-Multimodal-Object-Tracking, `WebUOT-1M/`)
and the MMOT toolkit's loader (`MMOT_Evaluation_Toolkit/got10k/datasets/uwvlt.py`) give it:
- frames are `imgs/%08d.jpg` from 1 when `imgs/` exists; else frame k is decoded from `<clip>.mp4` (`uoht_data.video`,
  a path `<clip>.mp4#<k>`). Either way the frame count must equal the box count, or the clip is a reject saying
  both numbers. The extraction script also writes `00000001.jpg` with the first box drawn on it into the clip
  folder itself: it is never read (only `imgs/` or the video are);
- boxes are comma-separated integers `x,y,w,h`; `0,0,0,0` marks an absent target (the toolkit's
  `accuracy/accuracy.py` tests exactly that), so visibility is `w > 0 and h > 0`. `absent.txt` is not read: the
  toolkit never reads it either, and its polarity is documented nowhere;
- `attributes.txt` holds 23 comma-separated codes; their meanings are those of the MMOT toolkit's
  `got10k/experiments/uwvlt.py` (`ATTRIBUTES` below): 16 yes/no attributes and seven categorical ones (target
  size, video length, object type, underwater visibility, scene, water colour, view), kept by name in the
  sequences table's `attributes` column, with `language.txt` in its `language` column.
Splits: `train` (the `Train` folder) and `test` (`Test`). Class names: none (the release has no per-clip class file).
"""

import os
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np

from uoht_data.errors import SourceError
from uoht_data.sources._common import (
    Plan,
    Reject,
    ScanOptions,
    VideoSequence,
    VideoShard,
    assemble_videos,
    escape_template,
    split,
    video_scan,
    visible_from_box,
)
from uoht_data.sources._frames import verify_sequences
from uoht_data.sources._listing import FrameFolder, list_frames, sequence_folders
from uoht_data.sources._meta import Codes, read_codes, read_sentence, with_meta
from uoht_data.sources._text import gather_box_files, parse_box_files
from uoht_data.spec import SourceSpec
from uoht_data.video import VideoInfo, probe, read_video_frame

FOLDERS = {"train": "Train", "test": "Test"}
BOX_FILE = "groundtruth_rect.txt"

# The 23 codes of attributes.txt in file order, with the values of the categorical ones, as the MMOT toolkit's
# ExperimentUWVLT.report reads them (its att_dict names 58 subsets over these 23 positions).
ATTRIBUTES: tuple[tuple[str, tuple[str, ...] | None], ...] = (
    ("low_resolution", None), ("fast_motion", None), ("scale_variation", None), ("aspect_ratio_variation", None),
    ("target_size", ("small", "medium", "big")),
    ("video_length", ("short", "medium", "long")),
    ("camera_motion", None), ("viewpoint_change", None), ("partial_occlusion", None), ("full_occlusion", None),
    ("out_of_view", None), ("rotation", None), ("deformation", None), ("similar_distractors", None),
    ("illumination_variation", None), ("motion_blur", None), ("partial_target_information", None),
    ("object_type", ("natural", "artificial")),
    ("camouflage", None),
    ("underwater_visibility", ("low", "medium", "high")),
    ("underwater_scene", ("sea", "river", "pool", "water_tank", "fish_tank", "basin", "bowl", "cup", "aquaria",
                          "pond", "puddle", "lake")),
    ("water_color", ("colorless", "ash", "gray", "green", "light_green", "dark", "blue_black", "deep_blue", "blue",
                     "light_blue", "partly_blue", "gray_blue", "light_yellow", "light_brown", "cyan",
                     "light_purple")),
    ("view", ("underwater", "fish_eye", "outside_water")),
)


def discover(root: Path, split: str, rejects: list[Reject]) -> tuple[str, list[str]]:
    """(split folder, clip folders holding `groundtruth_rect.txt`, in name order); other folders are rejects."""
    folder = root / FOLDERS[split]
    if not folder.is_dir():
        raise SourceError(f"no {FOLDERS[split]}/ folder under the WebUOT-1M root", folder)
    return FOLDERS[split], sequence_folders(str(folder), BOX_FILE, "clip", rejects)


def plan(source: SourceSpec, options: ScanOptions) -> Plan:
    """The split's clips, cut into `options.shards` runs of whole clips."""
    if not source.root.is_dir():
        raise SourceError("WebUOT-1M root is not a folder", source.root)
    rejects: list[Reject] = []
    folder, clips = discover(source.root, source.split, rejects)
    if options.set_total:
        options.set_total(len(clips))
    shards = [(str(source.root), folder, source.split, part, source.verify_images, options.workers)
              for part in split(clips, options.shards)]
    return Plan(shards, read_shard, partial(assemble_videos, rejects), [len(shard[3]) for shard in shards],
                start_shard, finish_shard)


def read_shard(shard: tuple[str, str, str, list[str], bool, int]) -> VideoShard:
    """Read the clips of one shard: boxes, frames (imgs/ or the video), attributes, language, images when verified.

    `start_shard`, then `finish_shard`. The box files are read first; then their one CSV pass (which holds no GIL)
    runs on a thread while this one reads the attribute and language files and finds every clip's frames (lists
    imgs/ or reads the video's header). The files are read here, not on a second thread: two threads that both run
    Python between system calls hand the GIL back and forth, and the build was no faster
    (benchmarks/webuot_scale.py). Then each clip is checked in order, its rejects in the order of a clip-by-clip read
    (a clip whose boxes or frames fail names no metadata file). Paths are strings, not `Path`s, and a clip's video is
    probed without a `stat` first (its absence is looked up only when the probe fails): per clip this is most of the
    build's time, and the tables are the same."""
    return finish_shard(start_shard(shard))


@dataclass
class _Started:
    """A shard read up to its box parse, which runs on `pool`."""

    shard: tuple[str, str, str, list[str], bool, int]
    pool: ThreadPoolExecutor
    parsing: Future
    codes: list[tuple[list[int] | None, Reject | None]]
    sentences: list[tuple[str | None, Reject | None]]
    found: list["_Found"]


def start_shard(shard: tuple[str, str, str, list[str], bool, int]) -> _Started:
    """The first half of `read_shard`: every file read, the box parse started on a thread of its own."""
    root, folder, _, clips, _, workers = shard
    base = os.path.join(root, folder)
    clip_dirs = [f"{base}/{clip}" for clip in clips]
    gathered = gather_box_files([f"{d}/{BOX_FILE}" for d in clip_dirs], clips)
    pool = ThreadPoolExecutor(1)
    try:
        parsing = pool.submit(parse_box_files, gathered, workers > 1)
        codes, sentences = _read_meta(clips, clip_dirs)
        found = [_find_frames(clip, clip_dir) for clip, clip_dir in zip(clips, clip_dirs, strict=True)]
    except BaseException:
        pool.shutdown(cancel_futures=True)
        raise
    return _Started(shard, pool, parsing, codes, sentences, found)


def finish_shard(started: _Started) -> VideoShard:
    """The second half of `read_shard`: the parse's result, then every clip checked and the shard's tables made."""
    root, folder, split_name, clips, verify, workers = started.shard
    try:
        box_files = started.parsing.result()
    finally:
        started.pool.shutdown()
    rejects: list[Reject] = []
    parsed: list[VideoSequence] = []
    attributes = Codes([name for name, _ in ATTRIBUTES], {})
    language: dict[str, str] = {}
    videos: dict[str, str] = {}  # clip -> its video, for the clips whose frames come from it
    for clip, box_file, frames, (code, bad_code), (sentence, bad_sentence) in zip(
            clips, box_files, started.found, started.codes, started.sentences, strict=True):
        if box_file.reject or box_file.boxes is None:
            rejects.extend([box_file.reject] if box_file.reject else [])
            continue
        sequence, video = _checked(clip, f"{folder}/{clip}", frames, box_file.boxes, split_name, rejects)
        if sequence is None:
            continue
        parsed.append(sequence)
        if video is not None:
            videos[clip] = video
        if bad_code:
            rejects.append(bad_code)
        elif code is not None:
            attributes.rows[clip] = code
        if bad_sentence:
            rejects.append(bad_sentence)
        if sentence:
            language[clip] = sentence
    verify_rejects: list[Reject] = []
    if verify:
        parsed = _verify(Path(root), parsed, {clip: Path(video) for clip, video in videos.items()}, verify_rejects,
                         workers)
    return VideoShard(with_meta(video_scan(parsed, rejects), attributes, language), verify_rejects)


def _read_meta(clips: list[str], clip_dirs: list[str]
               ) -> tuple[list[tuple[list[int] | None, Reject | None]], list[tuple[str | None, Reject | None]]]:
    """Every clip's attribute codes and language sentence, each with its reject (if any), in clip order."""
    codes = [read_codes(f"{d}/attributes.txt", clip, len(ATTRIBUTES)) for clip, d in zip(clips, clip_dirs, strict=True)]
    return codes, [read_sentence(f"{d}/language.txt", clip) for clip, d in zip(clips, clip_dirs, strict=True)]


@dataclass(slots=True)
class _Found:
    """Where a clip's frames are, before its boxes are known: `imgs/` listed (`frames`, or `bad` saying why not), or
    its video (`video`, with what its header says). Not frozen: a frozen dataclass sets each field through
    `object.__setattr__`, ~2x the time of this one's `__init__` (1,500 of them for WebUOT-1M)."""

    clip_dir: str
    frames: FrameFolder | None = None
    bad: Reject | None = None
    video: str | None = None
    info: VideoInfo | None = None


def _find_frames(clip: str, clip_dir: str) -> _Found:
    """The clip's `imgs/` listing when the folder is there, else the header of `<clip>.mp4`."""
    imgs = f"{clip_dir}/imgs"
    if os.path.isdir(imgs):
        frames, bad = list_frames(imgs, ("jpg",), clip)
        return _Found(clip_dir, frames=frames, bad=bad)
    video = f"{clip_dir}/{clip}.mp4"
    return _Found(clip_dir, video=video, info=probe(video))


def _checked(clip: str, relative: str, found: _Found, boxes: np.ndarray, split_name: str, rejects: list[Reject]
             ) -> tuple[VideoSequence | None, str | None]:
    """The clip's sequence from the frames `_find_frames` found and its boxes, with its video when they come from
    one; None (with a reject) when their count differs from the boxes' or the frames cannot be found."""
    clip_dir, frames, bad = found.clip_dir, found.frames, found.bad
    if found.info is None:
        imgs = f"{clip_dir}/imgs"
        if bad is None and frames is not None and not (frames.contiguous() and int(frames.numbers[0]) == 1):
            bad = Reject(clip, imgs, None, f"imgs/ frames are not 1..{len(frames.numbers)} without a gap")
        if bad is None and frames is not None and len(frames.numbers) != len(boxes):
            bad = Reject(clip, f"{clip_dir}/{BOX_FILE}", None,
                         f"{len(boxes)} boxes for {len(frames.numbers)} frames in imgs/")
        if bad is not None or frames is None:
            rejects.extend([bad] if bad else [])
            return None, None
        template, base, video = f"{escape_template(relative)}/imgs/{frames.template}", 1, None
    else:
        video, info = found.video, found.info
        if info.problem is not None and not os.path.exists(video):  # as Path.exists: a dangling link is absent
            rejects.append(Reject(clip, video, None, f"neither imgs/ nor {clip}.mp4 in the clip folder"))
            return None, None
        if info.problem is not None or info.frames != len(boxes):
            reason = info.problem or f"{info.frames} frames in the video for {len(boxes)} boxes in {BOX_FILE}"
            rejects.append(Reject(clip, video, None, reason))
            return None, None
        template, base = f"{escape_template(relative)}/{escape_template(clip)}.mp4#{{frame}}", 0
    return VideoSequence(sequence=clip, class_name=None, split=split_name, path_template=template, frame_base=base,
                         boxes=boxes, visible=visible_from_box(boxes)), video


def _verify(root: Path, parsed: list[VideoSequence], videos: dict[str, Path], rejects: list[Reject], workers: int
            ) -> list[VideoSequence]:
    """`verify_images = true`: imgs/ clips by the shared image checks; video clips by decoding their first and last
    frames (a truncated file has a header that still counts every frame), in clip order."""
    images = verify_sequences(root, [s for s in parsed if s.sequence not in videos], rejects, workers)
    kept_images = {s.sequence for s in images}
    kept: list[VideoSequence] = []
    for sequence in parsed:
        video = videos.get(sequence.sequence)
        if video is None:
            if sequence.sequence in kept_images:
                kept.append(sequence)
            continue
        first, last = read_video_frame(video, 0), read_video_frame(video, len(sequence.boxes) - 1)
        if first is None or last is None:
            which = "first" if first is None else f"last ({len(sequence.boxes) - 1})"
            rejects.append(Reject(sequence.sequence, str(video), None, f"cannot decode the video's {which} frame"))
            continue
        sequence.height, sequence.width = first.shape[:2]
        kept.append(sequence)
    return kept


__all__ = ["ATTRIBUTES", "BOX_FILE", "FOLDERS", "discover", "finish_shard", "plan", "read_shard", "start_shard"]
