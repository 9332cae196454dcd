"""Reading Rerun recordings back through Rerun's own API, for the viewer tests."""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from helpcue.viewer.layout import TIMELINE


@dataclass
class RrdContents:
    """One recording of an ``.rrd`` file: its ids, the timelines of its temporal data, and
    per entity the rows ``(originating time s, {component column: value})`` in time order
    (static rows have time None)."""

    application_id: str
    recording_id: str
    timelines: set[str] = field(default_factory=set)
    rows: dict[str, list[tuple[float | None, dict[str, Any]]]] = field(default_factory=lambda: defaultdict(list))

    def temporal(self, entity: str, column: str) -> list[tuple[float, Any]]:
        """(time, value) of ``entity``'s non-static rows that hold ``column``, in time order."""
        out = [(t, cols[column]) for t, cols in self.rows.get(entity, []) if t is not None and
               cols.get(column) is not None]
        return sorted(out, key=lambda x: x[0])

    @property
    def entities(self) -> set[str]:
        return {e for e, rows in self.rows.items() if any(t is not None for t, _c in rows)}


def read_rrd(path: Path, *, skip: tuple[str, ...] = ("EncodedImage:blob",)) -> RrdContents:
    """Every chunk of the file's one recording (columns in ``skip`` are marked present, not read)."""
    import pyarrow as pa
    from rerun.chunk import RrdReader

    reader = RrdReader(path)
    (store,) = reader.recordings()
    out = RrdContents(store.application_id, store.recording_id)
    for chunk in reader.stream():
        entity = chunk.entity_path.lstrip("/")
        batch = chunk.to_record_batch()
        names = [n for n in batch.schema.names if not n.startswith("rerun.controls")]
        out.timelines |= set(chunk.timeline_names)
        n = batch.num_rows
        times: list[float | None] = [None] * n
        if TIMELINE in names:
            ns = batch.column(TIMELINE).cast(pa.int64()).to_pylist()
            times = [None if v is None else v / 1e9 for v in ns]
        columns = {}
        for name in names:
            if name in chunk.timeline_names:
                continue
            columns[name] = [True] * n if name in skip else batch.column(name).to_pylist()
        for i in range(n):
            out.rows[entity].append((times[i], {k: v[i] for k, v in columns.items()}))
    return out


def _sorted_metadata(meta: dict[bytes, bytes] | None) -> list[tuple[bytes, bytes]]:
    return sorted((k, v) for k, v in (meta or {}).items() if k != b"rerun:id")


def rrd_data(path: Path) -> dict[str, Any]:
    """What two ``.rrd`` files of the same input share (``docs/viewer.md``, "Same input, same
    file?"): the recording's ids, and every chunk of the recording and of its layout as
    (entity, sorted metadata, columns with their types and sorted metadata, rows), without
    the Rerun row and chunk ids, the layout's wall-clock ``log_time``, the layout's
    recording id, and the order of chunks and metadata keys, which differ run to run."""
    from rerun.chunk import RrdReader

    reader = RrdReader(path)
    (store,) = reader.recordings()
    (layout,) = reader.blueprints()
    out: dict[str, Any] = {"application_id": store.application_id, "recording_id": store.recording_id,
                           "layout_application_id": layout.application_id}
    for name, entry, drop in (("recording", store, ()), ("layout", layout, ("log_time",))):
        chunks = []
        for chunk in reader.stream(store=entry):
            batch = chunk.to_record_batch()
            batch = batch.drop_columns([c for c in ("rerun.controls.RowId", *drop) if c in batch.schema.names])
            fields = [(f.name, str(f.type), _sorted_metadata(f.metadata)) for f in batch.schema]
            chunks.append(repr((chunk.entity_path, _sorted_metadata(batch.schema.metadata), fields,
                                batch.to_pylist())))
        out[name] = sorted(chunks)
    return out
