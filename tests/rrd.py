"""Reading a recording back with rerun's own reader (no viewer): rows per entity, sorted by tick."""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa
import rerun as rr


def read_rrd(path: Path) -> tuple[dict[str, dict[str, list]], set[str]]:
    """({entity: {column: values sorted by tick}} for temporal rows, {entity} with static data)."""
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
        for rb in parts:
            for k, name in enumerate(rb.schema.names):
                col = rb.column(k)
                if pa.types.is_timestamp(col.type) or pa.types.is_duration(col.type):
                    col = col.cast(pa.int64())  # nanoseconds
                columns.setdefault(name, []).extend(col.to_pylist())
        n = len(columns["tick"])
        for values in columns.values():
            values.extend([None] * (n - len(values)))
        order = sorted(range(n), key=lambda k: columns["tick"][k])
        out[entity] = {name: [values[k] for k in order] for name, values in columns.items()}
    return out, static
