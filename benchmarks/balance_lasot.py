"""OSTrack-recipe and UOHT-recipe underwater shares: LaSOT measured from its real annotations, the rest from the
literature, combined by the same code as `uoht stats --balance` (docs/balance.md explains every number).

Run: `python benchmarks/balance_lasot.py [FIG.png]` (default /tmp/uoht-bench/balance-recipes.png: the two recipes
side by side as `uoht stats --plot --compare` draws them). Builds the LaSOT train manifest (1120 sequences,
verify_images = false) into /tmp from /tmp/LaSOT or the shared annotations, with the default underwater class list
of `uoht_data.domain`.
The other sources are stand-in rows (no frames) with literature sequence and underwater counts; under dataset-first
sampling only each source's weight and underwater fraction matter, not its size.
"""

import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
from _shared import lasot_archive

from uoht_data.balance import Recipe, balance_report, plot_balance
from uoht_data.layouts import lasot_from_annotation_archive
from uoht_data.manifest import schema
from uoht_data.manifest.build import build_manifest
from uoht_data.manifest.load import Manifest, load_manifest
from uoht_data.spec import parse_spec

WORK = Path("/tmp/uoht-bench")
# (source, kind, sequences, underwater sequences): literature counts, not measured here.
# GOT-10k: OSTrack trains on GOT10K_vottrain (7,086 sequences, the package's split list); the paper counts 284
# underwater sequences (7 classes) in GOT-10k. COCO 2017 train: ~860k non-crowd annotations, each drawn like a
# one-frame sequence, no underwater class. TrackingNet: ~30k sequences, none underwater. RUOD: ~74k boxes in ~14k
# images, all underwater. FishExtend: all underwater; its size is not needed (taken as 10k here).
LITERATURE = (("got10k", "video", 7086, 284), ("coco", "image", 860_000, 0), ("trackingnet", "video", 30_132, 0),
              ("ruod", "image", 74_000, 74_000), ("fishextend", "image", 10_000, 10_000))
OSTRACK = {"lasot": 1.0, "got10k": 1.0, "coco": 1.0, "trackingnet": 1.0, "ruod": 0.0, "fishextend": 0.0}
UOHT = {"lasot": 1.0, "got10k": 1.0, "coco": 1.0, "trackingnet": 1.0, "ruod": 1.0, "fishextend": 1.0}
PAPER_LASOT_UNDERWATER = 16  # the paper's count of underwater LaSOT (train) sequences


def lasot_train_manifest() -> Manifest:
    out = WORK / "lasot-train-manifest"
    if not (out / schema.INFO_FILE).exists():
        root = Path("/tmp/LaSOT")
        if not (root / "airplane").is_dir():
            root = WORK / "LaSOT"
            if not (root / "airplane").is_dir():
                lasot_from_annotation_archive(lasot_archive(), root)
        spec = parse_spec({"name": "lasot-train", "sources": [
            {"kind": "lasot", "name": "lasot", "root": str(root), "split": "train", "verify_images": False}]},
            WORK / "lasot-train.toml")
        build_manifest(spec, out)
    return load_manifest(out)


def with_stand_ins(lasot: Manifest, lasot_underwater: int | None = None) -> Manifest:
    """The real LaSOT rows plus stand-in rows per literature source; optionally re-mark LaSOT's underwater count."""
    seqs = lasot.sequences
    if lasot_underwater is not None:  # the paper's per-sequence marking: any `lasot_underwater` rows will do
        domain = np.array(["open-air"] * seqs.num_rows, dtype=object)
        domain[:lasot_underwater] = "underwater"
        seqs = seqs.set_column(seqs.schema.get_field_index("domain"), "domain", pa.array(domain, pa.string()))
    parts = [seqs]
    info_sources = {"lasot": dict(lasot.info["sources"]["lasot"])}
    for name, kind, n, underwater in LITERATURE:
        frames = np.full(n, 100 if kind == "video" else 1, dtype=np.int32)
        domain = np.where(np.arange(n) < underwater, "underwater", "open-air")
        parts.append(schema.conform(pa.table({
            "source": [name] * n, "sequence": [str(i) for i in range(n)], "kind": [kind] * n,
            "class_name": domain.tolist(), "domain": domain.tolist(), "num_frames": frames, "num_visible": frames,
        }), schema.SEQUENCES))
        info_sources[name] = {"kind": name, "root": "/literature", "weight": 1.0}
    info = {**lasot.info, "sources": info_sources, "spec": {"name": "lasot+literature"}}
    return Manifest(lasot.root, info, pa.concat_tables(parts))


def underwater_share(manifest: Manifest, weights: dict[str, float]) -> tuple[float, float]:
    report = balance_report(manifest, weights)
    return report["domains"]["underwater"]["sample_share"], report["summary"]["open_air_per_underwater"]


def main() -> None:
    lasot = lasot_train_manifest()
    alone = balance_report(lasot)
    source = alone["sources"]["lasot"]
    classes = ", ".join(t["class"] for t in alone["classes"]["underwater"]["top"])
    print(f"LaSOT train (measured): {source['sequences']:,} sequences, {source['eligible']:,} eligible, "
          f"{source['underwater_sequences']} underwater by class ({classes})")
    print(f"  underwater fraction of LaSOT draws u_L = {source['underwater_share']:.4%}; LaSOT alone: "
          f"{alone['summary']['headline']}")
    for recipe, weights in (("OSTrack", OSTRACK), ("UOHT", UOHT)):
        n = sum(1 for w in weights.values() if w > 0)
        print(f"\n{recipe} recipe ({n} sources at weight 1): LaSOT's underwater contribution "
              f"1/{n} x u_L = {source['underwater_share'] / n:.4%}")
        for label, marked in (("class-level LaSOT (measured)", None),
                              (f"paper's {PAPER_LASOT_UNDERWATER} LaSOT sequences", PAPER_LASOT_UNDERWATER)):
            share, ratio = underwater_share(with_stand_ins(lasot, marked), weights)
            print(f"  {label:<32} + literature: underwater {share:.3%} -> open-air : underwater = {ratio:.1f} : 1")
    combined = with_stand_ins(lasot)
    figure = Path(sys.argv[1]) if len(sys.argv) > 1 else WORK / "balance-recipes.png"
    plot_balance([Recipe(f"{name} recipe (LaSOT measured, others literature)", balance_report(combined, weights))
                  for name, weights in (("OSTrack", OSTRACK), ("UOHT", UOHT))], figure)
    print(f"\nfigure: {figure}")


if __name__ == "__main__":
    main()
