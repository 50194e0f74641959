"""`PairDataset`: where a sample is made, a template/search pair from a manifest row, UOHT's or OSTrack's way.

Pairing per source (the spec's `pairing`, see `uoht_data.spec.DEFAULT_PAIRING`):
- "uoht": template and search are cut from one image and one box (a detection annotation; for a video row, one
  visible frame drawn uniformly); the search crop alone gets the paper's augmentations (`draw_uoht`).
- "ostrack": a video row pairs frames as OSTrack's sampler does, by `frame_sample_mode` (`pairs.frame_ids`); the
  default "causal" with one template and one search frame: the template frame t uniform over the visible frames
  before the last frame, the search frame uniform over the visible frames in [t + 1, t + gap) (upper bound
  exclusive, as OSTrack's `range`), gap = max_sample_interval, widened by `gap_increase` (and t redrawn) while
  there is none; an image row (COCO) repeats its image for every frame. OSTrack's transforms follow
  (`draw_ostrack`): grayscale and the joint flip act on every frame of the sample alike.

Multi-frame samples (`num_templates` k, `num_search` m, either > 1) stack each crop's tensors along a new first
dimension; a UOHT pair then cuts all its crops from its one frame, each search crop with its own jitter and
augmentation draw, the templates unaugmented. A frame shared by several crops is decoded once per sample.

A draw whose crop is empty (side < 1 px) or too large (`pairs.crop.MAX_CROP_SIDE`), all padding, or whose search
box centre leaves the crop is redrawn (new frames, jitter and augmentations from the same generator); each redraw is
counted by reason in `stats` and listed in the sample's `meta["redraws"]` (comma-joined; `meta["num_redraws"]`
counts them). After `max_redraws` failed draws another row of the same source is taken (so a source's share is
kept); after `max_sequence_redraws` rows the sample fails with a `ManifestError`.
Unusable images raise `ImageError` (a `SourceError`) naming the file: missing, empty, not an image, truncated, over
`images.MAX_IMAGE_PIXELS`, or not of the size the manifest records (images are decoded as stored, EXIF orientation
ignored: `uoht_data.images`). They are data errors, never silently redrawn.
"""

from collections import Counter
from collections.abc import Mapping, Sequence
from functools import cached_property
from pathlib import Path
from typing import Any, NamedTuple, Protocol

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from uoht_data.errors import ManifestError, PairError
from uoht_data.images import decode_image, decode_image_bytes, read_image_bytes
from uoht_data.jpeg_region import DecodedRegion, decode_region
from uoht_data.manifest.load import Manifest
from uoht_data.pairs.augment import OstrackDraw, Photometric, draw_ostrack, draw_uoht
from uoht_data.pairs.config import PAIRINGS, PairConfig
from uoht_data.pairs.crop import CropWindow, cut, cut_mask, jittered_window, reduction, source_region
from uoht_data.pairs.frame_ids import FrameIds, causal_ids, clip_ids, order_ids, trident_ids
from uoht_data.pairs.normalise import BRIGHTNESS_KEYS, lookup_tables, normalisation_constants
from uoht_data.pairs.target import centre_heatmap
from uoht_data.store.read import FrameStore
from uoht_data.video import video_frame
from uoht_data.workers import ensure_short_socket_dir

_JPEG_SUFFIXES = (".jpg", ".jpeg", ".JPG", ".JPEG")  # libjpeg scales in the DCT: reduced decode is a real saving
class Item(Protocol):
    """What `__getitem__` accepts besides a plain row index: `HybridSampler`'s `SampleItem(index, seed)`."""

    index: int
    seed: int


class PairDataset(Dataset):
    """Template/search training pairs from a manifest; `sample(row, seed)` is a pure function of (row, seed).

    A sample is a dict: `template` (3, 128, 128) and `search` (3, 256, 256) float32 RGB normalised with ImageNet
    mean/std; `template_box`, `search_box` x, y, w, h normalised by the crop side (not clipped, as OSTrack);
    `template_mask`, `search_mask` bool padding masks at crop resolution (True = outside the image; these are not
    OSTrack's candidate-elimination template mask); `heatmap` (16, 16) OSTrack's Gaussian centre target of
    `search_box`; `meta`: source, sequence, row, pairing, template_frame, search_frame (0-based), `augmentations`
    (names applied, comma-joined: "grayscale,hflip"), `num_redraws` and `redraws` (reasons, comma-joined). Every
    value is a tensor, number or string, so PyTorch's `default_collate` batches samples as they are.
    With k templates or m search frames (either > 1), `template`, `template_box`, `template_mask` gain a first
    dimension k, and `search`, `search_box`, `search_mask`, `heatmap` one of m; `meta` adds `template_frames` (k,)
    and `search_frames` (m,) int64, base template first, and `augmentations` lists each search crop's
    augmentations separated by ";" (UOHT pairs).
    With `PairConfig(output="uint8")`, `template` and `search` are the uint8 RGB crops as cut, (3, H, W) (or
    stacked), and `template_brightness` / `search_brightness` float32 hold each crop's brightness factor, () (or
    (k,), (m,)), 1 where none is drawn: `pairs.normalise.DeviceNormalise` turns a batch of them into the float32
    output, bit for bit, on the device. Everything else, and every random draw, is the same as for float32.

    `__getitem__` takes a `SampleItem` (its seed is used, so the same sampler seed and epoch give the same batches
    for any num_workers) or a plain row index, then seeded from (dataset `seed`, row): the same row gives the
    same sample every time, so prefer `SampleItem`s. `stats` counts redraws by reason (and, not a redraw,
    "single_visible_frame": a video row paired its one visible frame with itself) in this process only; each
    DataLoader worker has its own copy, so aggregate the batches' `meta["num_redraws"]` for a whole run.

    `store` (a folder written by `uoht pack` from this build of the manifest, or a `FrameStore` opened for it)
    gives the frames' bytes instead of their files: opened once here (a stale store is a `StoreError`), memory-mapped
    once per process, no file opened per frame. A store that copied the frames' bytes gives the very samples the
    files give; one packed with `--max-side` holds smaller frames, and the manifest's boxes are scaled to them. A
    DataLoader batch (`__getitems__`) asks the store for all its frames at once before reading them.
    """

    def __init__(self, manifest: Manifest, config: PairConfig = PairConfig(), seed: int = 0,  # noqa: B008 - frozen
                 pairing: Mapping[str, str] | None = None, store: FrameStore | str | Path | None = None) -> None:
        self.manifest = manifest
        self.config = config
        self.pairing = {**manifest.pairing, **(pairing or {})}
        for source, value in self.pairing.items():
            if not isinstance(value, str) or value not in PAIRINGS:
                raise PairError(f"pairing of source {source!r} is {value!r}; allowed: {', '.join(PAIRINGS)}")
        if not isinstance(config, PairConfig):
            raise PairError(f"config must be a PairConfig, got {type(config).__name__}")
        if not _is_integer(seed) or seed < 0:
            raise PairError(f"seed must be an integer >= 0, got {seed!r}")
        self.seed = int(seed)
        if isinstance(store, FrameStore):
            store.check(manifest)  # a store opened for another build of the manifest is a StoreError
        self.store = store if store is None or isinstance(store, FrameStore) else FrameStore.open(store, manifest)
        self.stats: Counter[str] = Counter()
        ensure_short_socket_dir()  # its DataLoader workers' sockets must fit AF_UNIX, whatever TMPDIR is
        self._mean255, self._inv_std255 = normalisation_constants(config.mean, config.std)

    def __len__(self) -> int:
        return len(self.manifest)

    def __getitem__(self, item: Item | int) -> dict[str, Any]:
        """The sample of a row index (an integer, numpy's too) or of a `SampleItem`; PairError for anything else (a
        bool, a float, a string), IndexError for a row outside the manifest."""
        return self.sample(*self._row_seed(item))

    def __getitems__(self, items: Sequence[Item | int]) -> list[dict[str, Any]]:
        """The samples of a batch's items, `[self[item] for item in items]` (a DataLoader with a batch size calls
        this, in each worker, and collates the list). From a store, the frames every item's first draw attempt reads
        are first asked of the kernel all at once (`FrameStore.prefetch`), so a cold batch waits for one overlapped
        read instead of one read per frame in turn (benchmarks/prefetch_batches.py). The plan (`_first_frames`)
        replays only the frame ids of each draw from a fresh generator, so samples, `stats` and errors are those of
        `__getitem__`; a redraw (rare) reads its frames unprefetched, and a first attempt redrawn before its decode
        leaves its frames merely read ahead."""
        if self.store is not None:
            self.store.prefetch([frame for item in items for frame in self._first_frames(item)])
        return [self[item] for item in items]

    def _row_seed(self, item: Item | int) -> tuple[int, int]:
        """(row, seed) of an item: a `SampleItem`'s, or a row index's with the seed made from (dataset `seed`, row);
        PairError for anything else, IndexError for a row index outside the manifest."""
        if isinstance(item, int | np.integer) and not isinstance(item, bool | np.bool_):
            row = int(item)
            if not 0 <= row < len(self.manifest):
                raise IndexError(f"row {row} outside manifest of {len(self.manifest)} sequences")
            return row, int(np.random.SeedSequence([self.seed, row]).generate_state(1, np.uint64)[0] >> np.uint64(1))
        index, seed = getattr(item, "index", None), getattr(item, "seed", None)
        if not all(_is_integer(v) for v in (index, seed)):
            raise PairError(f"PairDataset index must be a row number or a SampleItem(index, seed), got {item!r}")
        return int(index), int(seed)

    def _first_frames(self, item: Item | int) -> list[tuple[int, int]]:
        """The (row, frame)s that the first draw attempt of `item`'s sample reads, each once; none for a row outside
        the manifest (`sample` refuses it) or without a visible frame. The frame ids are the first draws of the
        sample's generator (`_draw`), so a fresh generator on the same seed replays them without touching the
        sample's; `_frames` counts into a throwaway counter, not `stats`."""
        row, seed = self._row_seed(item)
        if not 0 <= row < len(self.manifest):
            return []
        pairing = self.pairing[self.manifest.column("source")[row]]
        ids = self._frames(pairing, self.manifest.visible(row), np.random.default_rng(seed), Counter())
        return [] if isinstance(ids, str) else [(row, frame) for frame in sorted({*ids[0], *ids[1]})]

    @cached_property
    def photometric(self) -> Photometric:
        """albumentations transforms, built on first use (in each worker, after the fork)."""
        return Photometric(self.config)

    @cached_property
    def _rows_by_source(self) -> dict[str, np.ndarray]:
        sources = self.manifest.column("source")
        visible = self.manifest.column("num_visible")
        return {name: np.flatnonzero((sources == name) & (visible > 0)) for name in self.manifest.info["sources"]}

    def sample(self, row: int, seed: int) -> dict[str, Any]:
        """The pair for manifest row `row` drawn with `seed` (identical for identical arguments)."""
        if not 0 <= row < len(self.manifest):
            raise IndexError(f"row {row} outside manifest of {len(self.manifest)} sequences")
        rng = np.random.default_rng(seed)
        redraws: list[str] = []
        first = row
        for _ in range(self.config.max_sequence_redraws):
            cache: dict[tuple, DecodedRegion] = {}
            for _ in range(self.config.max_redraws):
                result = self._draw(row, rng, cache)
                if not isinstance(result, str):
                    result["meta"] |= {"num_redraws": len(redraws), "redraws": ",".join(redraws)}
                    return result
                self.stats[result] += 1
                redraws.append(result)
            self.stats["sequence_redrawn"] += 1
            redraws.append("sequence_redrawn")
            row = self._other_row(row, rng)
        source = self.manifest.column("source")[first]
        raise ManifestError(f"no usable pair from source {source!r} (row {first}, "
                            f"{self.config.max_sequence_redraws} sequences tried; redraws: {Counter(redraws)})",
                            self.manifest.root)

    def _other_row(self, row: int, rng: np.random.Generator) -> int:
        """Another row of `row`'s source with a visible frame, uniformly (`row` itself if it is the only one)."""
        rows = self._rows_by_source[self.manifest.column("source")[row]]
        rows = rows[rows != row]
        return int(rows[rng.integers(len(rows))]) if len(rows) else row

    def _draw(self, row: int, rng: np.random.Generator, cache: dict[tuple, DecodedRegion]) -> dict | str:
        """One attempt: a finished sample, or the reason it must be redrawn.

        The generator is read in this order: frame ids, augmentation draws (one `draw_uoht` per search crop, or one
        joint `draw_ostrack` and a flip and brightness per further crop), template windows, search windows, then
        the photometric steps; with k = m = 1 that is exactly the single-pair order, so those samples are unchanged.
        """
        cfg = self.config
        m = self.manifest
        source = m.column("source")[row]
        pairing = self.pairing[source]
        scale = 1.0 if self.store is None else self.store.scale(row)  # the boxes on the stored frames
        boxes = m.boxes(row) if scale == 1.0 else m.boxes(row) * scale
        frames = self._frames(pairing, m.visible(row), rng, self.stats)
        if isinstance(frames, str):
            return frames
        templates, searches = frames
        if pairing == "uoht":  # the templates unturned; each search crop mirrored and turned by its own draw
            draws = [draw_uoht(rng, cfg) for _ in searches]
            turns = ([(False, 0.0)] * len(templates), [(d.hflip, d.angle) for d in draws])
        else:
            joint = draw_ostrack(rng, cfg)
            crops = _ostrack_crops(rng, cfg, joint, len(templates), len(searches))
            turns = ([(f, 0.0) for f in crops[0]], [(f, 0.0) for f in crops[2]])
        try:
            twins = [jittered_window(boxes[t], cfg.template_factor, cfg.template_size, cfg.template_scale_jitter,
                                     cfg.template_center_jitter, rng, cfg.crop_convention, hflip, angle)
                     for t, (hflip, angle) in zip(templates, turns[0], strict=True)]
            swins = [jittered_window(boxes[s], cfg.search_factor, cfg.search_size, cfg.search_scale_jitter,
                                     cfg.search_center_jitter, rng, cfg.crop_convention, hflip, angle)
                     for s, (hflip, angle) in zip(searches, turns[1], strict=True)]
        except PairError:  # a box whose crop side passes MAX_CROP_SIDE (or is not finite): counted, like an empty one
            return "crop_too_large"
        if any(w.side < 1 for w in twins + swins):
            return "crop_empty"
        search_boxes = [w.crop_box(boxes[s], cfg.rotated_box) / cfg.search_size
                        for s, w in zip(searches, swins, strict=True)]
        if not all(_centre_inside(box) for box in search_boxes):
            return "box_outside_crop"
        sharing: dict[int, list[CropWindow]] = {}  # windows per frame: one decode per frame and sample
        for frame, window in zip((*templates, *searches), twins + swins, strict=True):
            sharing.setdefault(frame, []).append(window)
        decoded: dict[int, tuple[int, DecodedRegion]] = {}  # frame -> (reduction, decode), on its first crop
        template_cuts = []
        for t, window in zip(templates, twins, strict=True):
            template_cuts.append(self._cut(row, t, window, sharing[t], cache, decoded))
            if template_cuts[-1][1].all():
                return "template_all_padding"
        search_cuts = []
        for s, window in zip(searches, swins, strict=True):
            search_cuts.append(self._cut(row, s, window, sharing[s], cache, decoded))
            if search_cuts[-1][1].all():
                return "search_all_padding"
        # Crops stay BGR (as cut) unless a photometric step runs on them: those take RGB, as albumentations does.
        template_crops = [_Crop(crop, bgr=True) for crop, _ in template_cuts]
        search_crops = [_Crop(crop, bgr=True) for crop, _ in search_cuts]
        if pairing == "uoht":
            search_crops = [_Crop(self.photometric.uoht_search(c.rgb(), d, rng)) if d.photometric else c
                            for c, d in zip(search_crops, draws, strict=True)]
            brightness = ([1.0] * len(templates), [1.0] * len(searches))
            names = [",".join(d.names()) for d in draws]
        else:
            if joint.grayscale:  # joint: every crop of the sample, templates first
                template_crops = [_Crop(Photometric.grayscale(c.rgb(), rng)) for c in template_crops]
                search_crops = [_Crop(Photometric.grayscale(c.rgb(), rng)) for c in search_crops]
            brightness = (crops[1], crops[3])
            names = [",".join(joint.names() if not cfg.stacked else _stacked_ostrack_names(joint, crops))]
        template_boxes = [w.crop_box(boxes[t], cfg.rotated_box) / cfg.template_size
                          for t, w in zip(templates, twins, strict=True)]
        sample = {
            "template": [self._to_tensor(c, b) for c, b in zip(template_crops, brightness[0], strict=True)],
            "search": [self._to_tensor(c, b) for c, b in zip(search_crops, brightness[1], strict=True)],
            "template_box": [torch.from_numpy(b) for b in template_boxes],
            "search_box": [torch.from_numpy(b) for b in search_boxes],
            "template_mask": [torch.from_numpy(mask) for _, mask in template_cuts],
            "search_mask": [torch.from_numpy(mask) for _, mask in search_cuts],
            "heatmap": [torch.from_numpy(centre_heatmap(b, feat_sz=cfg.feat_size)) for b in search_boxes],
        }
        if cfg.output == "uint8":  # each crop's factor, for `DeviceNormalise` (1 where no jitter applies)
            for key, factors in zip(("template", "search"), brightness, strict=True):
                sample[BRIGHTNESS_KEYS[key]] = [torch.from_numpy(np.array(f, dtype=np.float32)) for f in factors]
        sample = {key: torch.stack(v) if cfg.stacked else v[0] for key, v in sample.items()}
        sample["meta"] = {"source": source, "sequence": m.column("sequence")[row], "row": row, "pairing": pairing,
                          "template_frame": templates[0], "search_frame": searches[0],
                          "augmentations": ";".join(names)}
        if cfg.stacked:
            sample["meta"] |= {"template_frames": torch.tensor(templates, dtype=torch.int64),
                               "search_frames": torch.tensor(searches, dtype=torch.int64)}
        return sample

    def _frames(self, pairing: str, visible: np.ndarray, rng: np.random.Generator,
                stats: Counter[str]) -> FrameIds | str:
        """(template frames, search frames), the base template first, or a redraw reason. A UOHT pair, an image
        row and a row with one visible frame repeat one frame for every crop (the last counted in `stats` as
        "single_visible_frame"); video rows paired the OSTrack way follow `frame_sample_mode` (`pairs.frame_ids`)."""
        cfg = self.config
        k, n = cfg.num_templates, cfg.num_search
        shown = np.flatnonzero(visible)
        if not len(shown):
            return "no_visible_frame"
        if pairing == "uoht" or len(visible) == 1:
            frame = int(shown[rng.integers(len(shown))])
            return (frame,) * k, (frame,) * n
        if len(shown) == 1:
            stats["single_visible_frame"] += 1
            return (int(shown[0]),) * k, (int(shown[0]),) * n
        mode, gap = cfg.frame_sample_mode, cfg.max_sample_interval
        if mode in ("trident", "trident_pro"):
            return trident_ids(visible, gap, mode == "trident_pro", rng)
        if mode == "clip":
            return clip_ids(visible, k, n, gap, cfg.gap_increase, cfg.clip_stride, rng)
        draw = order_ids if mode == "order" else causal_ids
        return draw(shown, len(visible), k, n, gap, cfg.gap_increase, rng)

    def _cut(self, row: int, frame: int, window: CropWindow, sharing: Sequence[CropWindow],
             cache: dict[tuple, DecodedRegion], decoded: dict[int, tuple[int, DecodedRegion]]
             ) -> tuple[np.ndarray, np.ndarray]:
        """BGR uint8 crop and padding mask of `window` on `frame`, from `frame`'s one decode for this draw (made by
        `_decoded` for the first of `sharing`, the windows cut from this frame, and kept in `decoded`)."""
        if frame not in decoded:
            decoded[frame] = self._decoded(row, frame, sharing, cache)
        reduce, region = decoded[frame]
        crop = cut(region.image, window, reduce, region.origin, region.frame_size)
        width, height = region.frame_size
        return crop, cut_mask(window, (height, width), reduce)

    def _decoded(self, row: int, frame: int, sharing: Sequence[CropWindow],
                 cache: dict[tuple, DecodedRegion]) -> tuple[int, DecodedRegion]:
        """(reduction, decode) of `frame` at the reduction all of `sharing` allow; of a JPEG, only the region they
        read (`pairs.crop.source_region`, `jpeg_region.decode_region`): the same pixels as the whole frame's.
        `cache` keeps the decodes of a sample's earlier draws."""
        path = self.manifest.frame_path(row, frame)
        # a store holds a video's frames as JPEGs (`uoht pack`); `decode_region` decodes any other bytes whole
        jpeg = path.suffix in _JPEG_SUFFIXES or (self.store is not None and video_frame(path) is not None)
        reduce = reduction(list(sharing)) if self.config.decode_reduced and jpeg else 1
        region = source_region(sharing, reduce) if jpeg else None
        decoded = cache.get((frame, reduce, region))
        if decoded is None:
            decoded = cache[(frame, reduce, region)] = self._decode(row, frame, reduce, region, path)
        return reduce, decoded

    def _decode(self, row: int, frame: int, reduce: int, region: tuple[int, int, int, int] | None,
                path: Path) -> DecodedRegion:
        """`frame` of `row` (its file `path`, `manifest.frame_path`) decoded at 1/`reduce` from its bytes
        (`_frame_bytes`): of a JPEG `region` alone, of anything else (a PNG, a video frame read from its file) the
        whole image."""
        data = self._frame_bytes(row, frame, path)
        if data is not None and region is not None:
            return decode_region(data, path, region, reduce, self._stored_size(row))
        image = (decode_image(path, reduce, self._stored_size(row)) if data is None else
                 decode_image_bytes(data, path, reduce, self._stored_size(row)))
        return DecodedRegion(image, (0, 0), (image.shape[1], image.shape[0]))

    def _frame_bytes(self, row: int, frame: int, path: Path) -> np.ndarray | None:
        """The encoded bytes (uint8) of `row`'s 0-based `frame`: from the store when there is one (checked against
        its checksum on every read: a `StoreError` names the shard and the frame), else from the frame's file `path`
        (an `ImageError` names it); None for a frame of a video file, which only `decode_image` decodes."""
        if self.store is not None:
            return self.store.frame_bytes(row, frame)
        return None if video_frame(path) is not None else read_image_bytes(path)

    def _stored_size(self, row: int) -> tuple[int, int] | None:
        """The (width, height) of `row`'s images as stored: the store's, else the manifest's (None when the build
        did not read them)."""
        if self.store is not None:
            return self.store.frame_size(row, 0)  # a row's frames share one size, as the manifest records it
        width, height = self._sizes[row]
        return None if width < 1 or height < 1 else (int(width), int(height))

    @cached_property
    def _sizes(self) -> np.ndarray:
        """(rows, 2) width and height per sequence row, 0 where the manifest has none (verify_images = false)."""
        columns = [self.manifest.column(name).astype(np.float64) for name in ("width", "height")]
        return np.nan_to_num(np.stack(columns, axis=1), nan=0.0)

    def _to_tensor(self, crop: "_Crop", brightness: float) -> torch.Tensor:
        """(H, W, 3) uint8 -> (3, H, W) float32 RGB: brightness factor (clamped at white, OSTrack), then mean/std
        (`pairs.normalise`); with `output` "uint8" the (3, H, W) uint8 RGB planes as cut (the factor travels beside).

        All three float steps are one 256-entry lookup table per channel (`cv2.LUT`), each plane written straight
        into the (3, H, W) tensor: one pass over the crop and no HWC -> CHW copy (half the time of a 3-channel LUT
        and a transpose). uint8 planes are split straight into theirs too (`cv2.split` into views of the tensor).
        A BGR crop's planes go to the channels in reverse: the same tensor as a BGR -> RGB conversion first, without
        that pass over the crop.
        """
        pixels = np.ascontiguousarray(crop.pixels)
        if self.config.output == "uint8":
            planes = np.empty((3, *pixels.shape[:2]), dtype=np.uint8)
            cv2.split(pixels, list(planes)[::-1] if crop.bgr else list(planes))
            return torch.from_numpy(planes)
        luts = lookup_tables(brightness, self._mean255, self._inv_std255)  # (3, 256), one row per channel
        out = np.empty((3, *pixels.shape[:2]), dtype=np.float32)
        for plane, channel in zip(cv2.split(pixels), (2, 1, 0) if crop.bgr else (0, 1, 2), strict=True):
            cv2.LUT(plane, luts[channel], dst=out[channel])
        return torch.from_numpy(out)


class _Crop(NamedTuple):
    """A cut crop's (H, W, 3) uint8 pixels and their channel order: BGR as cut, RGB once a photometric step ran."""

    pixels: np.ndarray
    bgr: bool = False

    def rgb(self) -> np.ndarray:
        """The pixels in RGB order (what albumentations and `Photometric` take)."""
        return cv2.cvtColor(self.pixels, cv2.COLOR_BGR2RGB) if self.bgr else self.pixels


def _centre_inside(box: np.ndarray) -> bool:
    """Whether the centre x + w / 2, y + h / 2 of a float32 box (x, y, w, h normalised to the crop) lies in [0, 1),
    added in float32 as numpy adds the box's halves (a sum rounded once to float32 from double is float32's own)."""
    x, y, w, h = box.tolist()
    return 0 <= np.float32(x + 0.5 * w) < 1 and 0 <= np.float32(y + 0.5 * h) < 1


def causal_frames(shown: np.ndarray, num_frames: int, max_gap: int, gap_increase: int,
                  rng: np.random.Generator) -> tuple[int, int]:
    """One template and one search frame by OSTrack's causal rule (`frame_ids.causal_ids` with k = m = 1) over the
    sorted visible frames `shown` (at least two): template t uniform over those before the last frame, search
    uniform over those in [t + 1, t + gap), upper bound exclusive; while there is none, t is redrawn and the gap
    widened by `gap_increase`. Both must be >= 1 (PairError), or a sequence whose visible frames lie further
    apart than `max_gap` would be redrawn forever."""
    if max_gap < 1 or gap_increase < 1:
        raise PairError(f"max_gap = {max_gap} and gap_increase = {gap_increase} must be >= 1")
    ids = causal_ids(shown, num_frames, 1, 1, max_gap, gap_increase, rng)
    if isinstance(ids, str):
        raise PairError(f"no causal pair in visible frames {shown.tolist()} of {num_frames}: {ids}")
    return ids[0][0], ids[1][0]


def _ostrack_crops(rng: np.random.Generator, config: PairConfig, joint: OstrackDraw, k: int,
                   m: int) -> tuple[list[bool], list[float], list[bool], list[float]]:
    """Per crop: whether it ends mirrored (the joint flip XOR its own) and its brightness factor; the first template
    and the first search crop take `joint`'s, each further crop draws its own flip, then its own factor."""
    low, high = max(0.0, 1.0 - config.brightness_jitter), 1.0 + config.brightness_jitter
    extra = [(bool(rng.random() < config.ostrack_crop_hflip), float(rng.uniform(low, high)))
             for _ in range(k + m - 2)]
    flips = [joint.template_hflip, *(f for f, _ in extra[: k - 1]), joint.search_hflip, *(f for f, _ in extra[k - 1:])]
    factors = [joint.template_brightness, *(b for _, b in extra[: k - 1]), joint.search_brightness,
               *(b for _, b in extra[k - 1:])]
    mirrored = [joint.hflip != f for f in flips]
    return mirrored[:k], factors[:k], mirrored[k:], factors[k:]


def _stacked_ostrack_names(joint: OstrackDraw, crops: tuple[list[bool], list[float], list[bool], list[float]]
                           ) -> list[str]:
    """OSTrack's applied augmentations of a multi-frame sample: the joint ones, then each crop that ends mirrored
    ("template1_mirrored", "search0_mirrored", 0-based), then "brightness"."""
    names = [name for name in ("grayscale", "hflip") if getattr(joint, name)]
    names += [f"template{i}_mirrored" for i, f in enumerate(crops[0]) if f]
    names += [f"search{i}_mirrored" for i, f in enumerate(crops[2]) if f]
    return [*names, "brightness"]


def _is_integer(value: object) -> bool:
    """An integer (Python's, numpy's, or a 0-d integer tensor as `default_collate` makes), not a bool."""
    if isinstance(value, torch.Tensor):
        return value.ndim == 0 and not value.is_floating_point() and not value.is_complex() \
            and value.dtype != torch.bool
    return isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_)


__all__ = ["PairDataset", "causal_frames"]
