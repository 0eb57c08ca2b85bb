"""Column helpers for rr.send_columns: the step index, one tensor per row, markdown tables."""

from __future__ import annotations

from functools import cache

import numpy as np
import pyarrow as pa
import rerun as rr

from .paths import TIMELINE


def steps(n: int) -> list[rr.TimeColumn]:
    """The `step` timeline for rows 0..n-1."""
    return [rr.TimeColumn(TIMELINE, sequence=np.arange(n, dtype=np.int64))]


@cache
def _tensor_component(kind: str):
    """(descriptor, arrow type) of the tensor-valued component of rr.Tensor / rr.BarChart."""
    if kind == "tensor":
        batch = rr.Tensor(np.zeros((1, 1), np.float32), dim_names=["a", "b"]).as_component_batches()
        want = "Tensor:data"
    else:
        batch = rr.BarChart(np.zeros(1, np.float32)).as_component_batches()
        want = "BarChart:values"
    for b in batch:
        if str(b.component_descriptor()) == want or want in repr(b.component_descriptor()):
            return b.component_descriptor(), b.as_arrow_array().type
    raise RuntimeError(f"rerun {rr.__version__}: no {want} component found")  # pragma: no cover


class _ArrowBatch:
    def __init__(self, descriptor, array: pa.Array):
        self._descriptor, self._array = descriptor, array

    def component_descriptor(self):
        return self._descriptor

    def as_arrow_array(self) -> pa.Array:
        return self._array


def tensor_column(stacked: np.ndarray, dim_names=None, kind: str = "tensor") -> rr.ComponentColumn:
    """One tensor per row (stacked [rows, *shape], float32) as a column for send_columns.

    `Tensor.columns` / `BarChart.columns` accept one tensor only ("Tensors do not support
    batches"), and building rows one archetype at a time costs ~0.6 ms each; this builds the same
    Arrow TensorData struct for all rows at once (test_rerun_stream checks it equals Rerun's own
    serialisation of each row)."""
    descriptor, dtype = _tensor_component(kind)
    x = np.ascontiguousarray(stacked, dtype=np.float32)
    rows, inner = x.shape[0], x.shape[1:]
    size = int(np.prod(inner)) if inner else 1
    shape = pa.ListArray.from_arrays(
        pa.array(np.arange(rows + 1, dtype=np.int32) * len(inner)),
        pa.array(np.tile(np.array(inner, np.uint64), rows), type=pa.uint64()),
        type=dtype.field("shape").type,
    )
    if dim_names is None:
        names = pa.nulls(rows, type=dtype.field("names").type)
    else:
        dim_names = [str(n) for n in dim_names]
        if len(dim_names) != len(inner):
            raise ValueError(f"{len(dim_names)} dim names for a {len(inner)}-d tensor")
        names = pa.ListArray.from_arrays(
            pa.array(np.arange(rows + 1, dtype=np.int32) * len(inner)),
            pa.array(dim_names * rows, type=pa.string()),
            type=dtype.field("names").type,
        )
    union = dtype.field("buffer").type
    fields = list(union)
    k = [f.name for f in fields].index("F32")
    children = [pa.nulls(0, type=f.type) for f in fields]
    children[k] = pa.ListArray.from_arrays(
        pa.array(np.arange(rows + 1, dtype=np.int32) * size), pa.array(x.reshape(-1)), type=fields[k].type
    )
    type_ids = pa.array(np.full(rows, union.type_codes[k], np.int8))
    offsets = pa.array(np.arange(rows, dtype=np.int32))
    buffer = pa.Array.from_buffers(
        type=union, length=rows, buffers=[None, type_ids.buffers()[1], offsets.buffers()[1]], children=children
    )
    data = pa.StructArray.from_arrays([shape, names, buffer], fields=list(dtype))
    return rr.ComponentColumn(descriptor, _ArrowBatch(descriptor, data))


@cache
def _strips_component():
    batch = rr.LineStrips2D([[(0.0, 0.0), (1.0, 1.0)]]).as_component_batches()
    b = next(b for b in batch if "LineStrips2D:strips" in str(b.component_descriptor()))
    return b.component_descriptor(), b.as_arrow_array().type


def strips_column(strips: np.ndarray) -> rr.ComponentColumn:
    """K line strips of P points each (strips [K, P, 2]) as one LineStrips2D:strips column (one
    strip per row; partition it like the other columns). `LineStrips2D.columns` converts strip by
    strip (~0.8 ms each); this builds the Arrow list array at once."""
    descriptor, dtype = _strips_component()
    x = np.ascontiguousarray(strips, dtype=np.float32)
    K, P = x.shape[0], x.shape[1] if x.ndim == 3 else 0
    points = pa.FixedSizeListArray.from_arrays(pa.array(x.reshape(-1)), type=dtype.value_type)
    data = pa.ListArray.from_arrays(pa.array(np.arange(K + 1, dtype=np.int32) * P), points, type=dtype)
    return rr.ComponentColumn(descriptor, _ArrowBatch(descriptor, data))


def md_table(rows, head=("", "")) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def markdown(text: str) -> rr.TextDocument:
    return rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN)
