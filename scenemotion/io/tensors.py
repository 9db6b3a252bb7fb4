"""Numpy arrays as Arrow columns, written to parquet as the project stores grids and frame tables.

Two layouts: `fixed_shape_tensor` (one flat fixed-size list per row plus its shape, for the scene cache's
grids, read back by pyarrow only) and nested `fixed_size_list` (`fixed_list_array`: a (J, 3) cell as
`fixed_size_list<fixed_size_list<float, 3>, J>`), which keeps each row's shape for every client that
reads parquet lists (duckdb `FLOAT[][]`, pandas nested arrays, Hugging Face `datasets`).

zstd compression, dictionary encoding off and byte_stream_split on: measured here to give the best
size/speed for smooth float grids (SDFs, height maps).
"""

from __future__ import annotations

import json
from typing import Any, BinaryIO, Mapping

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

PARQUET_OPTIONS: dict[str, Any] = {"compression": "zstd", "use_dictionary": False}


def json_metadata(meta: Mapping[str, Any]) -> dict[bytes, bytes]:
    """Parquet schema metadata: each value JSON-encoded under its key (read back with `json.loads`)."""
    return {k.encode(): json.dumps(v).encode() for k, v in meta.items()}


def tensor_array(batch: np.ndarray) -> pa.ExtensionArray:
    """A `fixed_shape_tensor` array whose rows are `batch[0], batch[1], ...` (shape (N, *cell))."""
    batch = np.ascontiguousarray(batch)
    cell = batch.shape[1:]
    size = int(np.prod(cell)) if cell else 1
    storage = pa.FixedSizeListArray.from_arrays(pa.array(batch.reshape(-1)), size)
    return pa.ExtensionArray.from_storage(pa.fixed_shape_tensor(pa.from_numpy_dtype(batch.dtype), list(cell)), storage)


def tensor_column(table: pa.Table, name: str) -> np.ndarray:
    """The column `name` of a table of `fixed_shape_tensor` rows, as one array (N, *cell)."""
    column = table.column(name).combine_chunks()
    if not isinstance(column.type, pa.FixedShapeTensorType):
        raise TypeError(f"column {name!r} is {column.type}, not a fixed_shape_tensor")
    return column.to_numpy_ndarray()


def fixed_list_array(batch: np.ndarray) -> pa.FixedSizeListArray:
    """Rows `batch[0], batch[1], ...` (shape (N, *cell)) as nested fixed-size lists, one level per cell axis."""
    batch = np.ascontiguousarray(batch)
    if batch.ndim < 2:
        raise ValueError(f"fixed_list_array needs (N, *cell) with at least one cell axis, got {batch.shape}")
    arr: pa.Array = pa.array(batch.reshape(-1))
    for size in reversed(batch.shape[1:]):
        arr = pa.FixedSizeListArray.from_arrays(arr, int(size))
    return arr


def array_column(table: pa.Table, name: str, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """The column `name` as one array (N, *cell), from nested fixed-size lists or a `fixed_shape_tensor`
    (older frame tables); variable-length lists (a file another tool rewrote) need the cell `shape`."""
    column = table.column(name).combine_chunks()
    if isinstance(column.type, pa.FixedShapeTensorType):
        out = column.to_numpy_ndarray()
    else:
        values, cell, variable = column, [], False
        while pa.types.is_fixed_size_list(values.type) or pa.types.is_list(values.type) \
                or pa.types.is_large_list(values.type):
            if values.null_count:
                raise ValueError(f"column {name!r} has null cells; a frame table has none: rewrite the file")
            if pa.types.is_fixed_size_list(values.type):
                cell.append(values.type.list_size)
            else:
                variable = True
            values = values.flatten()
        if values is column:
            raise TypeError(f"column {name!r} is {column.type}, not a list or tensor column")
        if variable and shape is None:
            raise ValueError(f"column {name!r} is {column.type}: pass the cell shape to read it as an array")
        dims = tuple(shape) if variable else tuple(cell)
        flat = values.to_numpy(zero_copy_only=False)
        if flat.size != len(column) * int(np.prod(dims)):
            raise ValueError(f"column {name!r}: {flat.size} values do not fill {len(column)} cells of {dims}")
        out = flat.reshape(len(column), *dims)
    if shape is not None and tuple(out.shape[1:]) != tuple(shape):
        raise ValueError(f"column {name!r} has cells {tuple(out.shape[1:])}, expected {tuple(shape)}")
    return out


def _split_leaves(name: str, t: pa.DataType) -> list[str]:
    """Parquet leaf paths under a column that byte_stream_split can encode (floats, int32, int64)."""
    if isinstance(t, pa.BaseExtensionType):
        t = t.storage_type
    if pa.types.is_fixed_size_list(t) or pa.types.is_list(t):
        return _split_leaves(f"{name}.list.element", t.value_type)
    return [name] if pa.types.is_floating(t) or pa.types.is_int32(t) or pa.types.is_int64(t) else []


def write_parquet(table: pa.Table, sink: str | BinaryIO) -> None:
    """Write with the project's options; byte_stream_split on every float/int32/int64 column (strings cannot)."""
    split = [leaf for f in table.schema for leaf in _split_leaves(f.name, f.type)]
    pq.write_table(table, sink, use_byte_stream_split=split or False, **PARQUET_OPTIONS)
