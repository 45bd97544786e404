"""Play back recordings: find a run's ``.rrd``, open it in the rerun viewer, or render it headless to a PNG.

The viewer is the ``rerun`` executable that ships inside the rerun-sdk wheel (``rerun_cli/rerun``), run as a
subprocess. Headless screenshots use ``rerun --headless --screenshot-to PNG``: an offscreen viewer that needs
no display (no X server, no Xvfb), only a Vulkan driver; on a machine without a GPU that is Mesa's software
rasteriser ``llvmpipe`` from the Debian package ``mesa-vulkan-drivers``.
"""

from __future__ import annotations

import importlib.util
import logging
import os
import shutil
import subprocess
from pathlib import Path

from sgm_odometry.errors import DataError, RunError

log = logging.getLogger(__name__)

#: Every .rrd file starts with these bytes (``RRF`` + format version, e.g. ``RRF2``).
RRD_MAGIC = b"RRF"
#: The file name the run directory uses (``run_output``); preferred when a folder holds several .rrd files.
RUN_RECORDING_NAME = "recording.rrd"


class ViewerError(RunError):
    """The rerun viewer could not be started or failed to render."""


def find_recording(path: Path | str) -> Path:
    """The ``.rrd`` file of a run directory (its ``recording.rrd``, or its only ``*.rrd``), or ``path`` itself.

    Raises RunError for a missing path or a folder without one recording, DataError for a file that is not
    an rrd recording.
    """
    p = Path(path)
    if not p.exists():
        raise RunError(f"{p}: no such run directory or .rrd file")
    if p.is_dir():
        preferred = p / RUN_RECORDING_NAME
        if preferred.is_file():
            p = preferred
        else:
            found = sorted(p.glob("*.rrd"))
            if not found:
                raise RunError(f"{p}: no .rrd recording in this folder (was the run made with --no-rerun?)")
            if len(found) > 1:
                names = ", ".join(f.name for f in found)
                raise RunError(f"{p}: several recordings ({names}); pass the .rrd file to view")
            p = found[0]
    check_rrd(p)
    return p


def check_rrd(path: Path) -> None:
    """Raise DataError unless ``path`` is a non-empty file that starts like an rrd recording."""
    try:
        with path.open("rb") as f:
            head = f.read(len(RRD_MAGIC) + 1)
    except OSError as err:
        raise DataError(f"{path}: cannot read the recording ({err.strerror})") from None
    if not head:
        raise DataError(f"{path}: empty recording (the run stopped before anything was logged?)")
    if not head.startswith(RRD_MAGIC):
        raise DataError(f"{path}: not a rerun recording (.rrd); pass a run directory or an .rrd file")


def rerun_executable() -> Path:
    """The ``rerun`` viewer binary shipped with rerun-sdk (``$RERUN_CLI_PATH`` overrides it)."""
    override = os.environ.get("RERUN_CLI_PATH")
    if override:
        return Path(override)
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin:
        exe = Path(spec.origin).parent / "rerun"
        if exe.is_file():
            return exe
    which = shutil.which("rerun")
    if which:
        return Path(which)
    raise ViewerError("rerun viewer executable not found; install the package's dependencies (rerun-sdk 0.41)")


def has_display() -> bool:
    """Whether a native viewer window can open (an X11 or Wayland display is set)."""
    return any(os.environ.get(k) for k in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"))


def viewer_command(rrd: Path, web: bool = False) -> list[str]:
    """The command line that opens ``rrd`` in the native viewer (or serves a web viewer with ``web``)."""
    cmd = [str(rerun_executable())]
    if web:
        cmd.append("--web-viewer")
    return [*cmd, str(rrd)]


def screenshot_command(rrd: Path, png: Path, window_size: tuple[int, int] = (1280, 720)) -> list[str]:
    """The command line that renders ``rrd`` headless (last frame, the recording's blueprint) to ``png``."""
    w, h = window_size
    return [
        str(rerun_executable()),
        "--headless",
        "--port", "auto",
        "--hide-welcome-screen",
        "--window-size", f"{int(w)}x{int(h)}",
        "--screenshot-to", str(png),
        str(rrd),
    ]


def open_viewer(path: Path | str, web: bool = False) -> int:
    """Open a run's recording in the rerun viewer and wait until it is closed; returns its exit status."""
    rrd = find_recording(path)
    if not web and not has_display():
        raise ViewerError(
            f"{rrd}: no display to open the viewer on (DISPLAY/WAYLAND_DISPLAY unset); "
            "use --screenshot PNG for a headless render, or --web to serve a web viewer"
        )
    cmd = viewer_command(rrd, web=web)
    log.info("running %s", " ".join(cmd))
    try:
        return subprocess.call(cmd)
    except OSError as err:
        raise ViewerError(f"{cmd[0]}: cannot start the rerun viewer ({err.strerror})") from None


def render_screenshot(
    path: Path | str,
    png: Path | str,
    window_size: tuple[int, int] = (1280, 720),
    timeout_s: float = 180.0,
) -> Path:
    """Render a run's recording headless to ``png`` (the last frame in the recording's blueprint).

    Needs a Vulkan driver (software: ``mesa-vulkan-drivers``) but no display. The PNG is at the viewer's
    pixel density (2x ``window_size`` here). Raises ViewerError with the viewer's last output on failure.
    """
    rrd = find_recording(path)
    png = Path(png)
    if not png.parent.is_dir():
        raise RunError(f"{png.parent}: folder for the screenshot does not exist")
    if png.exists():
        png.unlink()
    env = dict(os.environ)
    # Warnings (e.g. "software rasteriser detected") would show as toasts over the rendered view.
    env.setdefault("RUST_LOG", "error")
    cmd = screenshot_command(rrd, png, window_size)
    log.info("running %s", " ".join(cmd))
    try:
        res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout_s, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        raise ViewerError(f"{rrd}: headless rerun viewer did not finish the screenshot within {timeout_s:.0f} s") from None
    except OSError as err:
        raise ViewerError(f"{cmd[0]}: cannot start the rerun viewer ({err.strerror})") from None
    if res.returncode != 0 or not png.is_file():
        out = (res.stderr or "") + (res.stdout or "")
        if "render context" in out or "adapter" in out.lower():
            hint = "no Vulkan driver: install the Debian package mesa-vulkan-drivers (software rendering)"
        else:
            tail = [ln for ln in out.strip().splitlines() if ln.strip()][-1:] or ["no output"]
            hint = f"exit status {res.returncode}: {tail[0][:200]}"
        raise ViewerError(f"{rrd}: headless rerun screenshot failed ({hint})")
    return png
