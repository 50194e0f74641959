"""`uoht pack`: a manifest's frames packed into a frame store (a few large shard files and a Parquet index)."""

import os
from typing import Annotated

import typer

from uoht_cli.output import exit_codes, output
from uoht_data.store import pack_store


def pack_command(
    manifest: Annotated[str, typer.Argument(help="Manifest folder (what uoht build-manifest wrote).",
                                            metavar="MANIFEST", show_default=False)],
    out: Annotated[str, typer.Option("--out", "-o", help="Store folder to write (replaced atomically).",
                                     show_default=False)],
    workers: Annotated[int, typer.Option(min=1, help="Processes writing shards (1: all in this process).")] = 1,
    engine: Annotated[str, typer.Option(help="process, or ray: each shard written by a Ray task (needs uoht[ray]; "
                                             "every node must see the source roots and --out).")] = "process",
    address: Annotated[str | None, typer.Option(help="Ray cluster to use with --engine ray ('auto': the one "
                                                     "`ray start` made); default a new local instance.")] = None,
    max_side: Annotated[int | None, typer.Option(min=1, help="Re-encode frames whose longer side is over PX "
                                                             "pixels at that size (boxes scale: the store records "
                                                             "it); default copy every image file byte for byte.",
                                                 metavar="PX")] = None,
    quality: Annotated[int, typer.Option(min=1, max=100, help="JPEG quality of re-encoded frames and of frames "
                                                              "decoded from videos.")] = 90,
    restarts: Annotated[bool, typer.Option("--restarts", help="Store every JPEG frame with a restart marker every 8 "
                                                               "MCUs (a lossless copy: the same pixels, not the same "
                                                               "bytes), so training decodes only a crop's region; "
                                                               "recommended for uoht train. ~20 CPU ms a 1280x720 "
                                                               "frame (use --workers); files it cannot copy so are "
                                                               "copied as they are.")] = False,
) -> None:
    """Pack every frame MANIFEST references into a frame store at OUT: shard files, index.parquet, store.json.

    JPEG and PNG files are copied byte for byte (unless over --max-side, or JPEGs with --restarts: the same
    pixels); frames of .mp4 clips are encoded once at --quality. The store records the manifest's fingerprint: a
    store of an earlier build is refused when read. A missing or unreadable frame is one error line naming its file
    (exit 2), and nothing is written.
    """
    console = output()
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")  # FFmpeg's own warnings would be lines beside uoht's
    with exit_codes(console):
        if not manifest:
            console.fail("the MANIFEST argument is empty; give the manifest folder")
        if not out:
            console.fail("--out is empty; give the store folder to write")
        with console.progress() as progress:
            task = progress.add_task("frames", total=None)
            report = pack_store(manifest, out, workers=workers, engine=engine, max_side=max_side, quality=quality,
                                address=address, on_frames=lambda n: progress.advance(task, n), restarts=restarts)
    for what in report.recovered:
        console.info(what)
    relaid = f"{report.relaid:,} relaid with restart markers, " if restarts else ""
    console.result(f"{report.frames:,} frames ({report.copied:,} copied, {relaid}{report.encoded:,} encoded) in "
                   f"{report.shards:,} shards, {report.seconds:.1f} s")
    if restarts:
        console.result(f"restart markers refused by {report.refused:,} JPEG frames (stored without them)")
    if report.source_bytes:
        console.result(f"{report.bytes / 1e6:,.1f} MB, {report.bytes / report.source_bytes:.3f}x the "
                       f"{report.source_bytes / 1e6:,.1f} MB of the source files")
    console.wrote(report.out, "shard-*.bin, index.parquet, store.json")
