"""Arrow -> numpy without pyarrow's pandas shim (below sources and manifest: both read Arrow columns into numpy).

pyarrow's `to_numpy` and compute calls with Python scalars import pandas whenever it is installed (~0.3 s),
which alone would break the fresh-process load budget of a manifest; these helpers read the buffers directly.
"""

import numpy as np
import pyarrow as pa

_NUMERIC = {
    pa.int8(): np.int8, pa.int16(): np.int16, pa.int32(): np.int32, pa.int64(): np.int64,
    pa.uint8(): np.uint8, pa.uint32(): np.uint32, pa.float32(): np.float32, pa.float64(): np.float64,
}


def _bits(buffer: pa.Buffer, offset: int, length: int) -> np.ndarray:
    bits = np.unpackbits(np.frombuffer(buffer, dtype=np.uint8), bitorder="little")
    return bits[offset:offset + length].astype(bool)


def to_numpy(column: pa.ChunkedArray | pa.Array) -> np.ndarray:
    """Numbers as their numpy dtype (nullable integers as float64 with NaN), bools as bool, strings as objects."""
    array = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    kind = array.type
    if pa.types.is_dictionary(kind):
        values = np.empty(len(array.dictionary) + 1, dtype=object)
        values[:-1] = array.dictionary.to_pylist()  # one Python string per distinct value; values[-1] = None
        indices = to_numpy(array.indices)
        return values[np.where(np.isnan(indices), -1, indices).astype(np.int64) if indices.dtype.kind == "f"
                      else indices]
    if pa.types.is_string(kind) or pa.types.is_large_string(kind):
        return to_numpy(array.dictionary_encode())
    if pa.types.is_boolean(kind):
        values = _bits(array.buffers()[1], array.offset, len(array))
        return values if not array.null_count else np.where(_bits(array.buffers()[0], array.offset, len(array)),
                                                            values, False)
    dtype = _NUMERIC.get(kind)
    if dtype is None:
        raise TypeError(f"no numpy conversion for Arrow type {kind}")
    values = np.frombuffer(array.buffers()[1], dtype=dtype, count=len(array),
                           offset=array.offset * np.dtype(dtype).itemsize)
    if not array.null_count:
        return values
    valid = _bits(array.buffers()[0], array.offset, len(array))
    return np.where(valid, values.astype(np.float64), np.nan)
