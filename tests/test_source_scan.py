"""`video_scan`, the tables every video reader's sequences become: each sequence's visible count and frame rows
against a per-sequence recount, for any lengths (empty sequences included) and any box sizes (NaN, signed zeros,
infinities, subnormals)."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from uoht_data.sources._common import VideoSequence, video_scan, visible_from_box

_SIZES = st.sampled_from([0.0, -0.0, 1.0, -1.0, 3.5, np.nan, np.inf, -np.inf, 1e-45, 1e38])


@settings(max_examples=150, deadline=None)
@given(sizes=st.lists(st.lists(st.tuples(_SIZES, _SIZES), max_size=12), max_size=8))
def test_visible_counts_and_rows_match_a_per_sequence_recount(sizes: list[list[tuple[float, float]]]) -> None:
    sequences = []
    for k, pairs in enumerate(sizes):
        boxes = np.zeros((len(pairs), 4), np.float32)
        if pairs:
            boxes[:, 2:] = np.array(pairs, np.float32)
        sequences.append(VideoSequence(sequence=f"s{k}", class_name=None, split="train", path_template="{frame}.jpg",
                                       frame_base=1, boxes=boxes, visible=visible_from_box(boxes)))
    scan = video_scan(sequences, [])
    expected = [[bool(w > 0 and h > 0) for w, h in s.boxes[:, 2:].tolist()] for s in sequences]
    assert [s.visible.tolist() for s in sequences] == expected
    assert scan.sequences.column("num_visible").to_pylist() == [sum(v) for v in expected]
    assert scan.sequences.column("num_frames").to_pylist() == [len(v) for v in expected]
    assert scan.frames.column("visible").to_pylist() == [x for v in expected for x in v]
    assert scan.frames.column("frame").to_pylist() == [i for v in expected for i in range(len(v))]
    assert scan.frames.column("sequence").to_pylist() == [s.sequence for s in sequences for _ in s.boxes]
