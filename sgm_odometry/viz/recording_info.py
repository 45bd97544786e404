"""Read an ``.rrd`` recording back (rerun 0.41 ``rerun.chunk.RrdReader``): which entities, how many rows,
at which frames. Used by ``sgm-odometry view --summary`` and by the tests."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from rerun.chunk import RrdReader

from sgm_odometry.errors import DataError
from sgm_odometry.viz.playback import check_rrd, recording_parts
from sgm_odometry.viz.rerun_logger import TIMELINE


@dataclass
class EntitySummary:
    """One entity path of a recording.

    Attributes:
        rows: number of logged rows (temporal and static together).
        static_rows: of which static.
        frames: (F,) int64 sorted unique ``frame`` timeline values of its temporal rows.
        components: component column names (e.g. ``Points3D:positions``).
    """

    rows: int = 0
    static_rows: int = 0
    frames: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    components: set[str] = field(default_factory=set)


@dataclass
class RecordingSummary:
    """What a recording holds: its application id, entities, and the number of blueprint views."""

    application_id: str
    recording_id: str
    entities: dict[str, EntitySummary]
    n_views: int

    @property
    def frames(self) -> NDArray[np.int64]:
        """(F,) all ``frame`` timeline values present, sorted unique."""
        parts = [e.frames for e in self.entities.values()]
        return np.unique(np.concatenate(parts)) if parts else np.zeros(0, dtype=np.int64)


def summarize_recording(path: Path | str, include_parts: bool = True) -> RecordingSummary:
    """Read the whole recording of ``path`` (and its resume parts, ``<stem>.partK.rrd``) chunk by chunk.

    Loads every chunk: meant for checks and summaries, not for huge files. Works on files without a footer
    (a run killed hard).
    """
    p = Path(path)
    files = recording_parts(p) if include_parts else [p]
    frames: dict[str, list[NDArray[np.int64]]] = {}
    entities: dict[str, EntitySummary] = {}
    ids: set[tuple[str, str]] = set()
    n_views = 0
    for f in files:
        check_rrd(f)
        try:
            reader = RrdReader(f)
            recordings = reader.recordings()
        except Exception as err:  # the bindings raise plain ValueError/OSError with the decoder's message
            raise DataError(f"{f}: cannot read the rerun recording ({err})") from None
        if not recordings:
            raise DataError(f"{f}: the file holds no recording (only blueprints?)")
        store = recordings[0]
        ids.add((str(store.application_id), str(store.recording_id)))
        for chunk in reader.stream(store=store):
            ent = entities.setdefault(chunk.entity_path, EntitySummary())
            ent.rows += chunk.num_rows
            rb = chunk.to_record_batch()
            ent.components.update(n for n in rb.schema.names if ":" in n)
            if chunk.is_static:
                ent.static_rows += chunk.num_rows
            elif TIMELINE in rb.schema.names:
                frames.setdefault(chunk.entity_path, []).append(
                    np.asarray(rb.column(TIMELINE).to_numpy(zero_copy_only=False), dtype=np.int64)
                )
        if f == files[0]:
            for bp in reader.blueprints():
                paths = {c.entity_path for c in reader.stream(store=bp)}
                n_views += sum(1 for q in paths if q.startswith("/view/") and q.count("/") == 2)
    if len(ids) > 1:
        raise DataError(f"{p}: its part files hold different recordings {sorted(ids)}; view them one by one")
    for name, parts in frames.items():
        entities[name].frames = np.unique(np.concatenate(parts))
    ((application_id, recording_id),) = ids
    return RecordingSummary(application_id=application_id, recording_id=recording_id, entities=entities, n_views=n_views)
