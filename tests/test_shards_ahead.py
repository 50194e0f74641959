"""A plan read in this process one shard ahead (`Plan.start` / `Plan.finish`): every shard's `finish(start(shard))`
in shard order, each `start` before the `finish` of the shard before it; errors in shard order; a started shard
always finished (its thread joined), also when a later step fails or the results are dropped. Then the WebUOT-1M
reader, which reads this way, gives the same scan as its one-call `read_shard`."""

from pathlib import Path

import numpy as np
import pytest
from test_source_webuot1m import write_clip

from uoht_data.sources import ScanOptions
from uoht_data.sources._common import Plan, assemble_videos, run, submit
from uoht_data.sources.webuot1m import plan as webuot_plan
from uoht_data.spec import load_spec


class _Log:
    """start / finish that record what they did, failing where asked."""

    def __init__(self, fail_start: int | None = None, fail_finish: int | None = None) -> None:
        self.events: list[str] = []
        self.fail_start, self.fail_finish = fail_start, fail_finish

    def start(self, shard: int) -> int:
        self.events.append(f"start {shard}")
        if shard == self.fail_start:
            raise ValueError(f"start {shard} failed")
        return shard

    def finish(self, shard: int) -> str:
        self.events.append(f"finish {shard}")
        if shard == self.fail_finish:
            raise ValueError(f"finish {shard} failed")
        return f"read {shard}"


def _plan(log: _Log, count: int) -> Plan:
    return Plan(list(range(count)), lambda shard: log.finish(log.start(shard)), list, start=log.start,
                finish=log.finish)


def test_each_shard_starts_before_the_one_before_it_finishes() -> None:
    log = _Log()
    assert list(submit(_plan(log, 3), ScanOptions())) == ["read 0", "read 1", "read 2"]
    assert log.events == ["start 0", "start 1", "finish 0", "start 2", "finish 1", "finish 2"]


def test_a_start_that_fails_is_raised_after_the_shard_before_it() -> None:
    log = _Log(fail_start=2)
    results = submit(_plan(log, 4), ScanOptions())
    assert [next(results), next(results)] == ["read 0", "read 1"]
    with pytest.raises(ValueError, match="start 2 failed"):
        next(results)
    assert log.events == ["start 0", "start 1", "finish 0", "start 2", "finish 1"]


def test_a_finish_that_fails_still_finishes_the_shard_started_after_it() -> None:
    log = _Log(fail_finish=0)
    with pytest.raises(ValueError, match="finish 0 failed"):
        list(submit(_plan(log, 3), ScanOptions()))
    assert log.events == ["start 0", "start 1", "finish 0", "finish 1"]


def test_results_dropped_early_finish_the_started_shard() -> None:
    log = _Log()
    results = submit(_plan(log, 5), ScanOptions())
    assert next(results) == "read 0"
    results.close()
    assert log.events == ["start 0", "start 1", "finish 0", "finish 1"]


def test_another_map_reads_each_shard_in_one_call() -> None:
    log = _Log()
    assert list(submit(_plan(log, 2), ScanOptions(map=lambda read, shards: [read(s) for s in shards]))) == [
        "read 0", "read 1"]
    assert log.events == ["start 0", "finish 0", "start 1", "finish 1"]


def test_webuot1m_read_ahead_is_its_one_call_read(tmp_path: Path) -> None:
    root = tmp_path / "WebUOT-1M"
    for k in range(9):
        boxes = np.array([[k + 1, 2, 8, 6]] * (3 + k % 3), dtype=float)
        write_clip(root, f"clip-{k}", boxes, imgs=k % 2 == 0)
    (root / "Train" / "clip-4" / "groundtruth_rect.txt").write_bytes(b"1,2,3\n")  # a reject in a middle shard
    spec = tmp_path / "spec.toml"
    spec.write_text(f'[[sources]]\nkind = "webuot1m"\nroot = "{root}"\nsplit = "train"\nverify_images = false\n')
    source = load_spec(spec).sources[0]
    options = ScanOptions(shards=4)
    ahead = run(webuot_plan(source, options), options)
    plan = webuot_plan(source, options)
    whole = assemble_videos([], [plan.read(shard) for shard in plan.shards])
    assert ahead.sequences.equals(whole.sequences) and ahead.frames.equals(whole.frames)
    assert [(r.path, r.line, r.reason) for r in ahead.rejects] == [(r.path, r.line, r.reason) for r in whole.rejects]
    assert ahead.sequences.num_rows == 8 and len(ahead.rejects) == 1
