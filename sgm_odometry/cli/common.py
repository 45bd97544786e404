"""Helpers shared by CLI commands: --config/--json options, JSON output, honest 'not yet' messages."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any


def add_config_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, default=None, metavar="FILE", help="YAML config merged over the defaults")


def add_json_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", type=Path, default=None, metavar="PATH", help="also write the figures as JSON to PATH")


def load_config_arg(args: argparse.Namespace):  # type: ignore[no-untyped-def]
    """Validate ``--config`` exactly as ``dump-config`` does; raises ConfigError."""
    from sgm_odometry.config import load_config

    return load_config(getattr(args, "config", None))


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if hasattr(obj, "tolist"):
        return _jsonable(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def write_json(path: Path | None, payload: dict[str, Any]) -> None:
    """Write ``payload`` as JSON to ``path`` (no-op for None); NaN/inf become null."""
    if path is None:
        return
    from sgm_odometry.errors import SgmError

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(_jsonable(payload), indent=2) + "\n")
    except OSError as err:
        raise SgmError(f"{path}: cannot write JSON ({err.strerror})") from None


def not_available(command: str, issue: int, what: str) -> int:
    """Tell the user plainly that a command is not built yet; exit code 3."""
    where = f" (tracked in issue {issue})" if issue else ""
    print(f"sgm-odometry {command}: not available yet: {what}{where}.", file=sys.stderr)
    return 3


def stale_cache_note(min_bytes: int = 1_000_000_000) -> str | None:
    """One line about stale training caches under the default cache root (see ``sgm-odometry cache``), or None
    when they take less than ``min_bytes``."""
    from sgm_odometry.cache_store import cache_home, list_caches, prunable

    try:
        stale = prunable(list_caches())
    except OSError:  # an unreadable cache folder must not stop a training
        return None
    size = sum(e.size_bytes for e in stale)
    if size < min_bytes:
        return None
    return (f"note: {size / 1e9:.1f} GB of stale training caches under {cache_home()} (built by an older simulator); "
            "`sgm-odometry cache --prune` removes them")
