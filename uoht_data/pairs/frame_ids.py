"""Which frames of a video row a multi-frame sample is cut from: one function per `frame_sample_mode`.

Each function re-implements the rules of its reference sampler (docs/training.md cites files and lines):
- `causal_ids`: OSTrack's `TrackingSampler.getitem`, causal branch (lib/train/data/sampler.py);
- `order_ids`: ODTrack's variant of that branch, template ids and search ids each sorted into time order;
- `trident_ids`: STARK's `get_frame_ids_trident` ("trident", and "trident_pro", whose dynamic templates may be
  frames where the target is not visible);
- `clip_ids`: uoht's own clip draw for sequence-level training (ARTrack, ODTrack): m consecutive search frames at
  a fixed or random stride after the base template.
All draw with replacement, as OSTrack's `random.choices` does, over the sorted visible frames `shown`, and take
their randomness from the sample's generator only. Each returns (template ids, search ids), the base template
first, or a redraw reason (a string) when the row cannot give such a sample at all, so no loop runs forever.
"""

import numpy as np

FRAME_SAMPLE_MODES = ("causal", "order", "trident", "trident_pro", "clip")
FrameIds = tuple[tuple[int, ...], tuple[int, ...]]


def causal_ids(shown: np.ndarray, num_frames: int, k: int, m: int, max_gap: int, gap_increase: int,
               rng: np.random.Generator) -> FrameIds | str:
    """OSTrack's causal draw: a base frame b uniform over the visible frames in [k - 1, num_frames - m); k - 1
    earlier templates uniform over the visible frames in [b - gap, b); m search frames uniform over those in
    [b + 1, b + gap), upper bound exclusive as OSTrack's `range(min_id, max_id)`; gap = max_gap + widening. When
    the earlier templates or the search frames find no visible frame, b is redrawn and the widening grows by
    `gap_increase` (OSTrack: 5). A row where no base frame has a visible frame after it (and, for k > 1, one
    before it) is refused up front ("sequence_too_short", "no_causal_frames"), so the widening loop always ends:
    once the gap spans the row, every feasible base succeeds."""
    bases = shown[(shown >= k - 1) & (shown < num_frames - m)]
    if not len(bases):
        return "sequence_too_short"
    feasible = bases < shown[-1]
    if k > 1:
        feasible &= bases > shown[0]
    if not feasible.any():
        return "no_causal_frames"
    widening = 0
    while True:
        base = int(bases[rng.integers(len(bases))])
        earlier: tuple[int, ...] = ()
        if k > 1:
            lo, hi = np.searchsorted(shown, (base - max_gap - widening, base))
            if hi == lo:
                widening += gap_increase
                continue
            earlier = tuple(int(f) for f in shown[rng.integers(lo, hi, size=k - 1)])
        lo, hi = np.searchsorted(shown, (base + 1, base + max_gap + widening))
        widening += gap_increase
        if hi > lo:
            picks = (rng.integers(lo, hi),) if m == 1 else rng.integers(lo, hi, size=m)  # k=m=1 draws as before
            return (base, *earlier), tuple(int(shown[p]) for p in picks)


def order_ids(shown: np.ndarray, num_frames: int, k: int, m: int, max_gap: int, gap_increase: int,
              rng: np.random.Generator) -> FrameIds | str:
    """ODTrack's draw: OSTrack's causal one, then the template ids and the search ids each sorted ascending (the
    base template, the latest, comes last; the search window still starts after it, as in ODTrack)."""
    ids = causal_ids(shown, num_frames, k, m, max_gap, gap_increase, rng)
    return ids if isinstance(ids, str) else (tuple(sorted(ids[0])), tuple(sorted(ids[1])))


def trident_ids(visible: np.ndarray, max_gaps: tuple[int, ...], allow_invisible: bool,
                rng: np.random.Generator) -> FrameIds | str:
    """STARK's trident draw: the initial template t and the search frame s uniform over the visible frames; one
    dynamic template per entry g of `max_gaps`, uniform over the visible frames (any frame if `allow_invisible`,
    "trident_pro") in [s, s + g) when t >= s, else in [s - g, s); all redrawn while one finds none. t = s has a
    dynamic template in reach (s itself), so the loop ends."""
    shown = np.flatnonzero(visible)
    if not len(shown):
        return "no_visible_frame"
    while True:
        template, search = (int(shown[i]) for i in rng.integers(len(shown), size=2))
        dynamic: list[int] = []
        for gap in max_gaps:
            lo, hi = (search, search + gap) if template >= search else (search - gap, search)
            lo, hi = max(lo, 0), min(hi, len(visible))
            pool = np.arange(lo, hi) if allow_invisible else shown[(shown >= lo) & (shown < hi)]
            if not len(pool):
                break
            dynamic.append(int(pool[rng.integers(len(pool))]))
        else:
            return (template, *dynamic), (search,)


def clip_ids(visible: np.ndarray, k: int, m: int, max_gap: int, gap_increase: int, stride: int | tuple[int, int],
             rng: np.random.Generator) -> FrameIds | str:
    """A clip: the stride d (`stride`, or uniform over [low, high] for a pair), a base template b uniform over the
    visible frames whose m search frames b + d, b + 2d, ..., b + m d all lie in the row and are visible, and k - 1
    earlier templates as in `causal_ids` (within the gap before b, widened and b redrawn while there is none)."""
    num_frames = len(visible)
    d = int(stride) if not isinstance(stride, tuple) else int(rng.integers(stride[0], stride[1] + 1))
    last = num_frames - d * m  # bases lie in [k - 1, last)
    if last <= k - 1:
        return "sequence_too_short"
    ok = visible[:last].copy()
    for i in range(1, m + 1):
        ok &= visible[d * i : last + d * i]
    ok[: k - 1] = False
    shown = np.flatnonzero(visible)
    if not len(shown):
        return "no_visible_clip"
    if k > 1:
        ok[: shown[0] + 1] = False  # a base needs a visible frame before it
    bases = np.flatnonzero(ok)
    if not len(bases):
        return "no_visible_clip"
    widening = 0
    while True:
        base = int(bases[rng.integers(len(bases))])
        lo, hi = np.searchsorted(shown, (base - max_gap - widening, base))
        if k > 1 and hi == lo:
            widening += gap_increase
            continue
        earlier = tuple(int(f) for f in shown[rng.integers(lo, hi, size=k - 1)]) if k > 1 else ()
        return (base, *earlier), tuple(base + d * i for i in range(1, m + 1))


__all__ = ["FRAME_SAMPLE_MODES", "FrameIds", "causal_ids", "clip_ids", "order_ids", "trident_ids"]
