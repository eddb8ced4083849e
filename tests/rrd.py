"""Reading a recording back with rerun's own reader (no viewer): rows per entity, in log order by tick."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import rerun as rr

ROW_ID = "rerun.controls.RowId"


def read_rrd(path: Path) -> tuple[dict[str, dict[str, list]], set[str]]:
    """({entity: {column: values sorted by tick}} for temporal rows, {entity} with static data).

    An entity's chunks hold different columns (a ``Clear`` chunk has no positions), so each
    chunk's missing columns are padded with None where that chunk's rows are: chunks flushed
    together come out of rerun's batcher in an order that changes from process to process.
    Rows of one tick keep the order they were logged in (their row ids are time-ordered).
    """
    batches: dict[str, list[pa.RecordBatch]] = {}
    static: set[str] = set()
    for chunk in rr.chunk.RrdReader(path).stream():
        if chunk.is_static:
            static.add(chunk.entity_path)
            continue
        batches.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    out: dict[str, dict[str, list]] = {}
    for entity, parts in batches.items():
        columns: dict[str, list] = {}
        n = 0
        for rb in parts:
            for k, name in enumerate(rb.schema.names):
                col = rb.column(k)
                if pa.types.is_timestamp(col.type) or pa.types.is_duration(col.type):
                    col = col.cast(pa.int64())  # nanoseconds
                columns.setdefault(name, [None] * n).extend(col.to_pylist())
            n += rb.num_rows
            for values in columns.values():
                values.extend([None] * (n - len(values)))
        ticks, row_ids = columns["tick"], columns[ROW_ID]
        order = sorted(range(n), key=lambda k: (ticks[k], row_ids[k]))
        out[entity] = {name: [values[k] for k in order] for name, values in columns.items()}
    return out, static


def image_at(columns: dict[str, list], k: int) -> np.ndarray:
    """Row ``k`` of an entity's ``Image`` rows (from ``read_rrd``) as an (H, W[, C]) array."""
    fmt = columns["Image:format"][k][0]
    pixels = np.asarray(columns["Image:buffer"][k][0], dtype=np.uint8)
    return pixels.reshape(fmt["height"], fmt["width"], -1).squeeze(axis=2)
