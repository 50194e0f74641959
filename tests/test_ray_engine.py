"""`--engine ray`: the six fixture sources, shards read as Ray tasks, give the local engine's tables row for row."""

from pathlib import Path

import pytest
from conftest import parquet_tables, six_sources, write_spec

from uoht_data.manifest import schema
from uoht_data.manifest.build import build_manifest
from uoht_data.manifest.ray_engine import local_temp_dir
from uoht_data.spec import load_spec

ray = pytest.importorskip("ray")


@pytest.fixture(scope="module")
def local_ray():  # noqa: ANN201
    temp = local_temp_dir()  # the suite runs under a TMPDIR too long for Ray's sockets
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False,
             **({"_temp_dir": temp} if temp else {}))
    yield
    ray.shutdown()


def test_ray_engine_writes_the_local_engines_tables_row_for_row(tmp_path: Path, local_ray: None) -> None:
    spec = load_spec(six_sources(tmp_path / "data"))
    local = build_manifest(spec, tmp_path / "local", workers=1)
    distributed = build_manifest(spec, tmp_path / "ray", workers=2, engine="ray")
    assert distributed.summaries == local.summaries
    assert distributed.rejects.num_rows >= 6  # every source but FishExtend contributes at least one
    expected, got = parquet_tables(tmp_path / "local"), parquet_tables(tmp_path / "ray")
    assert sorted(got) == sorted(expected) and schema.SEQUENCES_FILE in got
    for name, table in expected.items():
        assert got[name].equals(table), name
    assert (tmp_path / "ray" / schema.INFO_FILE).is_file()


def test_a_source_error_under_the_ray_engine_is_the_readers_one_line_error(tmp_path: Path, local_ray: None) -> None:
    spec = write_spec(tmp_path / "spec.toml", f'[[sources]]\nkind = "coco"\nroot = "{tmp_path / "coco"}"\n')
    (tmp_path / "coco" / "annotations").mkdir(parents=True)
    (tmp_path / "coco" / "annotations" / "instances_train2017.json").write_text("{broken")
    from uoht_data.errors import SourceError

    with pytest.raises(SourceError, match="broken JSON") as error:
        build_manifest(load_spec(spec), tmp_path / "out", engine="ray")
    assert type(error.value) is SourceError and "instances_train2017.json" in str(error.value)
    assert not (tmp_path / "out").exists()
