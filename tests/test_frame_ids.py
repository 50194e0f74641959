"""pairs.frame_ids: each mode's frame ids against a plain re-reading of its reference sampler (OSTrack's, ODTrack's,
STARK's trident) on sequences with absent frames, over thousands of seeded draws; invariants; hostile rows."""

import random
from collections import Counter

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.stats import chi2_contingency

from uoht_data.errors import PairError
from uoht_data.pairs.config import PairConfig
from uoht_data.pairs.frame_ids import causal_ids, clip_ids, order_ids, trident_ids

N = 60
VISIBLE = np.ones(N, bool)
VISIBLE[[0, 1, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 30, 31, 45, 50, 51, 52, 53, 54, 55, 56]] = False
SHOWN = np.flatnonzero(VISIBLE)
DRAWS = 4000


def _visible_ids(rand: random.Random, visible: np.ndarray, num: int, lo: int | None = None, hi: int | None = None,
                 allow_invisible: bool = False) -> list[int] | None:
    """OSTrack's `_sample_visible_ids`, read literally: `num` choices with replacement in range(lo, hi)."""
    if num == 0:
        return []
    lo = 0 if lo is None or lo < 0 else lo
    hi = len(visible) if hi is None or hi > len(visible) else hi
    valid = [i for i in range(lo, hi) if allow_invisible or visible[i]]
    return rand.choices(valid, k=num) if valid else None


def _reference_causal(rand: random.Random, visible: np.ndarray, k: int, m: int, max_gap: int,
                      sort: bool = False) -> tuple[list[int], list[int]]:
    """OSTrack's causal branch of `TrackingSampler.getitem` (ODTrack's when `sort`), read literally."""
    search, widening = None, 0
    while search is None:
        base = _visible_ids(rand, visible, 1, k - 1, len(visible) - m)
        earlier = _visible_ids(rand, visible, k - 1, base[0] - max_gap - widening, base[0])
        if earlier is None:
            widening += 5
            continue
        templates = base + earlier
        if sort:
            templates.sort()
        search = _visible_ids(rand, visible, m, max(templates) + 1, max(templates) + max_gap + widening)
        if sort and search is not None:
            search.sort()
        widening += 5
    return templates, search


def _reference_trident(rand: random.Random, visible: np.ndarray, gaps: tuple[int, ...],
                       pro: bool) -> tuple[list[int], list[int]]:
    """STARK's `get_frame_ids_trident`, read literally."""
    extra: list[int | None] = []
    while None in extra or not extra:
        extra = []
        template = _visible_ids(rand, visible, 1)
        search = _visible_ids(rand, visible, 1)
        for gap in gaps:
            lo, hi = (search[0], search[0] + gap) if template[0] >= search[0] else (search[0] - gap, search[0])
            found = _visible_ids(rand, visible, 1, lo, hi, allow_invisible=pro)
            extra += [None] if found is None else found
    return template + extra, search


def _same_distribution(a: list, b: list) -> bool:
    """Whether two samples of values look drawn from one distribution: a chi-square homogeneity test at p = 0.001
    (values seen fewer than 10 times in both pooled together into one bin). Seeded, so never flaky."""
    ca, cb = Counter(a), Counter(b)
    values = sorted(set(ca) | set(cb))
    common = [v for v in values if ca[v] + cb[v] >= 10]
    rare = [v for v in values if ca[v] + cb[v] < 10]
    table = [[ca[v] for v in common] + [sum(ca[v] for v in rare)], [cb[v] for v in common] + [sum(cb[v] for v in rare)]]
    table = [row if rare else row[:-1] for row in table]
    return len(table[0]) < 2 or chi2_contingency(table)[1] > 1e-3


def _ours(function, *args) -> list[tuple[tuple[int, ...], tuple[int, ...]]]:
    rng = np.random.default_rng(0)
    return [function(*args, rng) for _ in range(DRAWS)]


@pytest.mark.parametrize(("k", "m", "gap"), [(1, 1, 4), (2, 3, 6), (3, 2, 3)])
def test_causal_ids_follow_ostracks_rules_and_distribution(k: int, m: int, gap: int) -> None:
    ours = _ours(causal_ids, SHOWN, N, k, m, gap, 5)
    rand = random.Random(0)
    reference = [_reference_causal(rand, VISIBLE, k, m, gap) for _ in range(DRAWS)]
    for templates, search in ours:
        base = templates[0]
        assert len(templates) == k and len(search) == m
        assert VISIBLE[list(templates)].all() and VISIBLE[list(search)].all()  # only visible frames
        assert k - 1 <= base < N - m
        assert all(t < base for t in templates[1:]) and all(s > base for s in search)  # templates before search
    # Same distributions of the base frame, of the search offsets and of the earlier templates' offsets: the gap
    # bounds, the exclusive upper bound and the widening by 5 all show in them (N = 60 frames, 4000 draws).
    for part in (lambda ids: ids[0][0], lambda ids: [s - ids[0][0] for s in ids[1]],
                 lambda ids: [ids[0][0] - t for t in ids[0][1:]]):
        flat = [v for ids in ours for v in np.atleast_1d(part(ids))]
        flat_ref = [v for ids in reference for v in np.atleast_1d(part(ids))]
        if flat or flat_ref:
            assert _same_distribution(flat, flat_ref)


def test_causal_search_window_excludes_its_upper_bound() -> None:
    """OSTrack's `range(base + 1, base + gap)`: with every frame visible and gap 3, the search frame is 1 or 2
    frames after the template, never 3 (uoht before this change drew from (t, t + 3], so 3 as often as 1 or 2)."""
    rng = np.random.default_rng(0)
    offsets = Counter(s[0] - t[0] for t, s in (causal_ids(np.arange(20), 20, 1, 1, 3, 5, rng) for _ in range(2000)))
    assert set(offsets) == {1, 2}


def test_causal_gap_widens_by_gap_increase_per_failed_try() -> None:
    """Visible frames 3 and 31 only, gap 3: [4, 3 + 3 + w) reaches 31 once the widening w >= 26, i.e. after 6
    failed tries at +5 (w = 30); at +13, after 2 (w = 26). Either way the pair is found, never an endless loop."""
    rng = np.random.default_rng(0)
    assert {causal_ids(np.array([3, 31]), 40, 1, 1, 3, 5, rng) for _ in range(50)} == {((3,), (31,))}
    assert {causal_ids(np.array([3, 31]), 40, 1, 1, 3, 13, rng) for _ in range(50)} == {((3,), (31,))}
    # Frames 3 and 28 (25 apart): found with w = 25 at +5, so a search window ending exactly at 28 excludes it.
    assert {causal_ids(np.array([3, 28]), 40, 1, 1, 3, 5, rng) for _ in range(20)} == {((3,), (28,))}


def test_order_ids_are_causal_ids_sorted_in_time() -> None:
    ours = _ours(order_ids, SHOWN, N, 3, 2, 6, 5)
    rand = random.Random(0)
    reference = [_reference_causal(rand, VISIBLE, 3, 2, 6, sort=True) for _ in range(DRAWS)]
    for templates, search in ours:
        assert list(templates) == sorted(templates) and list(search) == sorted(search)
        assert templates[-1] < search[0] and VISIBLE[list(templates + search)].all()
    for position in range(3):
        assert _same_distribution([t[position] for t, _ in ours], [t[position] for t, _ in reference])
    assert _same_distribution([s[1] - t[-1] for t, s in ours], [s[1] - t[-1] for t, s in reference])


@pytest.mark.parametrize("pro", [False, True])
def test_trident_ids_follow_starks_rules_and_distribution(pro: bool) -> None:
    gaps = (5, 20)
    ours = _ours(trident_ids, VISIBLE, gaps, pro)
    rand = random.Random(0)
    reference = [_reference_trident(rand, VISIBLE, gaps, pro) for _ in range(DRAWS)]
    for (first, *dynamic), (search,) in ours:
        assert VISIBLE[first] and VISIBLE[search] and len(dynamic) == len(gaps)
        for frame, gap in zip(dynamic, gaps, strict=True):
            assert (search <= frame < search + gap) if first >= search else (search - gap <= frame < search)
            assert pro or VISIBLE[frame]
    if pro:  # trident_pro allows frames where the target is absent as dynamic templates
        assert not all(VISIBLE[list(t[1:])].all() for t, _ in ours)
    for position in range(3):
        assert _same_distribution([t[position] - s[0] for t, s in ours],
                                [t[position] - s[0] for t, s in reference])


@pytest.mark.parametrize("stride", [1, 3, (1, 4)])
def test_clip_ids_are_visible_consecutive_frames_at_the_stride(stride) -> None:
    ours = _ours(clip_ids, VISIBLE, 2, 4, 10, 5, stride)
    strides = set()
    for (base, earlier), search in ours:
        d = search[0] - base
        strides.add(d)
        assert search == tuple(base + d * i for i in range(1, 5))
        assert VISIBLE[[base, earlier, *search]].all() and earlier < base
    assert strides == ({stride} if isinstance(stride, int) else {1, 2, 3, 4})


def test_hostile_rows_give_a_reason_not_a_loop() -> None:
    rng = np.random.default_rng(0)
    assert causal_ids(np.arange(10), 10, 2, 10, 5, 5, rng) == "sequence_too_short"  # m larger than the sequence
    assert causal_ids(np.array([4]), 10, 2, 1, 5, 5, rng) == "no_causal_frames"  # one visible frame, k = 2
    assert clip_ids(np.ones(10, bool), 1, 10, 5, 5, 1, rng) == "sequence_too_short"
    assert clip_ids(VISIBLE, 1, 30, 5, 5, 1, rng) == "no_visible_clip"  # no 31 visible frames in a row


def test_pair_config_refuses_unusable_frame_sampling() -> None:
    with pytest.raises(ValueError, match="num_templates = 0"):
        PairConfig(num_templates=0)
    with pytest.raises(PairError, match="num_search = -1"):
        PairConfig(num_search=-1)
    with pytest.raises(PairError, match="needs a tuple of gaps"):
        PairConfig(frame_sample_mode="trident", num_templates=2, max_sample_interval=200)
    with pytest.raises(PairError, match="makes num_templates = 3"):
        PairConfig(frame_sample_mode="trident_pro", num_templates=2, max_sample_interval=(200, 100))
    with pytest.raises(PairError, match="max_sample_interval"):
        PairConfig(frame_sample_mode="causal", max_sample_interval=(200,))
    with pytest.raises(PairError, match="frame_sample_mode = 'stark'"):
        PairConfig(frame_sample_mode="stark")
    with pytest.raises(PairError, match="clip_stride"):
        PairConfig(frame_sample_mode="clip", clip_stride=(3, 1))
    assert PairConfig(frame_sample_mode="trident", num_templates=3, max_sample_interval=(200, 50)).stacked
    assert not PairConfig().stacked


@example(visible=[False] * 4, k=2, m=1, gap=1, mode="clip", seed=1)  # no visible frame: was an IndexError
@settings(max_examples=300, deadline=None)
@given(visible=st.lists(st.booleans(), min_size=1, max_size=40), k=st.integers(1, 4), m=st.integers(1, 6),
       gap=st.integers(1, 30), mode=st.sampled_from(["causal", "order", "clip", "trident"]), seed=st.integers(0, 99))
def test_any_row_gives_valid_ids_or_a_reason(visible, k, m, gap, mode, seed) -> None:
    """Whatever the visibility, counts and gap: the draw ends, with visible in-range ids or a redraw reason."""
    visible = np.array(visible)
    shown = np.flatnonzero(visible)
    rng = np.random.default_rng(seed)
    if mode == "trident":
        ids = trident_ids(visible, (gap,) * (k - 1), False, rng)
    elif mode == "clip":
        ids = clip_ids(visible, k, m, gap, 5, (1, 3), rng)
    elif len(shown):
        ids = (causal_ids if mode == "causal" else order_ids)(shown, len(visible), k, m, gap, 5, rng)
    else:
        return
    if isinstance(ids, str):
        assert ids in ("sequence_too_short", "no_causal_frames", "no_visible_clip", "no_visible_frame")
        return
    templates, search = ids
    assert len(templates) == k and len(search) == (1 if mode == "trident" else m)
    assert visible[list(templates + search)].all()
    if mode != "trident":
        assert max(templates) < min(search)
