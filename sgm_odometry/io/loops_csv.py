"""``loops.csv``: every loop-closure decision of a run, accepted and rejected, one row each.

Columns: ``query_frame, match_frame, accepted (0/1), score, n_matches, reason``, then the estimated
``T_match_query`` (maps points of the query scan into the match scan, LiDAR frames) as 12 row-major values
``T00 .. T23`` (empty for a candidate rejected before a transform existed).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.errors import DataError

_T_COLS = [f"T{r}{c}" for r in range(3) for c in range(4)]
COLUMNS = ["query_frame", "match_frame", "accepted", "score", "n_matches", "reason", *_T_COLS]


@dataclass(frozen=True)
class LoopRecord:
    """One loop-closure decision. ``T_match_query`` is (4,4) or None."""

    query_frame: int
    match_frame: int
    accepted: bool
    score: float
    n_matches: int
    reason: str
    T_match_query: NDArray[np.float64] | None = None


class LoopsCsvWriter:
    """Appends rows to an open ``loops.csv`` and flushes each one (an interrupted run keeps its rows)."""

    def __init__(self, fh: TextIO, write_header: bool = True) -> None:
        self._fh = fh
        self._w = csv.writer(fh)
        if write_header:
            self._w.writerow(COLUMNS)
            fh.flush()

    def write(self, rec: LoopRecord) -> None:
        T = [""] * 12 if rec.T_match_query is None else [f"{v:.17g}" for v in rec.T_match_query[:3, :4].reshape(-1)]
        self._w.writerow(
            [rec.query_frame, rec.match_frame, int(rec.accepted), f"{rec.score:.6g}", rec.n_matches, rec.reason, *T]
        )
        self._fh.flush()


def read_loops_csv(path: Path | str) -> list[LoopRecord]:
    """Read a ``loops.csv`` written by :class:`LoopsCsvWriter`. Raises DataError on a malformed file."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: loops.csv not found")
    out: list[LoopRecord] = []
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        missing = [c for c in COLUMNS[:6] if c not in (reader.fieldnames or [])]
        if missing:
            raise DataError(f"{path}: not a loops.csv (missing columns {missing})")
        for line_no, row in enumerate(reader, start=2):
            try:
                T = None
                if row.get("T00"):
                    T = np.eye(4)
                    T[:3, :4] = np.array([float(row[c]) for c in _T_COLS]).reshape(3, 4)
                out.append(
                    LoopRecord(
                        query_frame=int(row["query_frame"]),
                        match_frame=int(row["match_frame"]),
                        accepted=row["accepted"].strip() in ("1", "true", "True"),
                        score=float(row["score"]),
                        n_matches=int(row["n_matches"]),
                        reason=row["reason"],
                        T_match_query=T,
                    )
                )
            except (ValueError, KeyError, TypeError):
                raise DataError(f"{path}:{line_no}: malformed loops.csv row") from None
    return out
