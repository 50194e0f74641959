"""Per-sequence metadata columns (`attributes`, `language`) of the sequences table, and the small text files they
come from (`attributes.txt` of comma-separated integer codes, `language.txt` / `nlp.txt` of one sentence).

The columns are added to a shard's table after its image checks, by sequence name, so that a sequence dropped by
`verify_images` takes its metadata with it.
"""

import re
from dataclasses import dataclass
from itertools import chain

import numpy as np
import pyarrow as pa

from uoht_data.sources._common import Reject, SourceScan, quote
from uoht_data.sources._text import BOM, read_bytes

ATTRIBUTES_TYPE = pa.map_(pa.string(), pa.int16())
# A file of codes: fields of 1 to 5 ASCII digits, split by commas and ASCII whitespace (what `split` splits on).
_CODES = re.compile(rb"[\s,]*[0-9]{1,5}(?:[\s,]+[0-9]{1,5})*[\s,]*")
LANGUAGE_LIMIT = 4096  # characters of a language file kept (the longest TNL2K / WebUOT-1M sentences are ~300)


@dataclass(frozen=True)
class Codes:
    """Attribute codes of the sequences that have them, each a list in the order of the shared `keys` (a dataset's
    fixed attribute list): the column is built from flat lists, without a dict per sequence."""

    keys: list[str]
    rows: dict[str, list[int]]


def with_meta(scan: SourceScan, attributes: dict[str, dict[str, int]] | Codes, language: dict[str, str]
              ) -> SourceScan:
    """`scan` with `attributes` and `language` columns (null for a sequence that has none)."""
    names = scan.sequences.column("sequence").to_pylist()
    if isinstance(attributes, Codes):
        rows = [attributes.rows.get(n) for n in names]
        attribute_column = _attribute_column([len(attributes.keys) if r is not None else None for r in rows],
                                             attributes.keys * sum(r is not None for r in rows),
                                             list(chain.from_iterable(r for r in rows if r is not None)))
    else:
        found = [attributes.get(n) for n in names]
        attribute_column = _attribute_column([len(r) if r is not None else None for r in found],
                                             list(chain.from_iterable(r for r in found if r)),
                                             list(chain.from_iterable(r.values() for r in found if r)))
    language_column = pa.array([language.get(n) for n in names], pa.string())
    sequences = scan.sequences.append_column("attributes", attribute_column).append_column("language",
                                                                                            language_column)
    return SourceScan(sequences, scan.frames, scan.rejects)


def _attribute_column(lengths: list[int | None], keys: list[str], values: list[int]) -> pa.MapArray:
    """The `attributes` column: each row's number of (key, value) pairs (None: null) and all the pairs' keys and
    values, flat, in row order. Built from the flat arrays and their offsets: converting the rows as Python lists of
    pairs costs ~0.3 s for WebUOT-1M's 1,500 x 23 codes, this ~5 ms."""
    offsets = np.zeros(len(lengths) + 1, np.int32)
    np.cumsum(np.fromiter((n or 0 for n in lengths), np.int32, len(lengths)), out=offsets[1:])
    return pa.MapArray.from_arrays(pa.array(offsets), pa.array(keys, pa.string()), pa.array(values, pa.int16()),
                                   type=ATTRIBUTES_TYPE, mask=pa.array([n is None for n in lengths], pa.bool_()))


def read_codes(path: str, sequence: str, count: int) -> tuple[list[int] | None, Reject | None]:
    """`count` comma- (or whitespace-) separated small non-negative integers; a reject naming the file and the first
    bad field when unreadable, of another length, or not integers in 0..32767. The sequence stays usable (its boxes
    do not depend on the file): every reason ends in "kept, no attributes"."""
    try:
        data = read_bytes(path).removeprefix(BOM)
    except OSError as exc:
        return None, Reject(sequence, path, None, f"cannot read attribute file: {exc.strerror}; kept, no attributes")
    text = data.replace(b",", b" ").split()
    if _CODES.fullmatch(data):  # every field ASCII digits, at most 5 (one match; the loop below names a bad one)
        values = list(map(int, text))
        if len(values) == count and max(values) <= 32767:
            return values, None
    for index, field in enumerate(text):
        if not field.isdigit() or len(field) > 5 or int(field) > 32767:
            return None, Reject(sequence, path, 1, f"attribute {index + 1} is not a small integer: "
                                                   f"{quote(field, 20)}; kept, no attributes")
    return None, Reject(sequence, path, None, f"{len(text)} attribute codes, expected {count}; kept, no attributes")


def read_sentence(path: str, sequence: str) -> tuple[str | None, Reject | None]:
    """The one-sentence language description of a sequence (whitespace collapsed); None without a reject when the
    file is missing (a description is optional), a reject when it is not UTF-8 or holds a NUL byte."""
    try:
        data = read_bytes(path)
    except FileNotFoundError:
        return None, None
    except OSError as exc:
        return None, Reject(sequence, path, None, f"cannot read language file: {exc.strerror}; kept, no language")
    try:
        text = data.removeprefix(BOM).decode("utf-8")
    except UnicodeDecodeError as exc:
        return None, Reject(sequence, path, None, f"language file is not UTF-8 (byte {exc.start}); kept, no language")
    if "\x00" in text:
        return None, Reject(sequence, path, None, "language file holds a NUL byte; kept, no language")
    return " ".join(text.split())[:LANGUAGE_LIMIT] or None, None


__all__ = ["ATTRIBUTES_TYPE", "Codes", "read_codes", "read_sentence", "with_meta"]
