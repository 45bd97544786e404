"""Provenance marker of a simulated KITTI-layout sequence: ``sequences/XX/simulation.json``.

The simulator writes it next to ``calib.txt``; readers use it to tell simulated data from real KITTI scans
(real KITTI needs KISS-ICP's vertical-angle correction, the simulator's ideal HDL-64E does not). The file is a
JSON object (seed, route, frames, simulator code hash, package version); its presence is what counts.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

SIMULATION_MARKER = "simulation.json"


def write_simulation_marker(seq_dir: Path | str, metadata: dict[str, Any]) -> Path:
    """Write ``seq_dir/simulation.json`` with ``metadata`` (JSON-serialisable); returns its path."""
    path = Path(seq_dir) / SIMULATION_MARKER
    path.write_text(json.dumps({"generator": "sgm-odometry simulator", **metadata}, indent=2, sort_keys=True) + "\n")
    return path


def read_simulation_marker(seq_dir: Path | str) -> dict[str, Any] | None:
    """The marker's content, or None when ``seq_dir`` has no marker (real data).

    An unreadable or malformed marker still marks the sequence as simulated (logged), with empty metadata.
    """
    path = Path(seq_dir) / SIMULATION_MARKER
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        log.warning("%s: unreadable simulation marker (%s); treating the sequence as simulated", path, err)
        return {}
    if not isinstance(data, dict):
        log.warning("%s: simulation marker is not a JSON object; treating the sequence as simulated", path)
        return {}
    return data

