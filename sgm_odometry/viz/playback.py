"""Play back recordings: find a run's ``.rrd``, open it in the rerun viewer, or render it headless to a PNG.

The viewer is the ``rerun`` executable that ships inside the rerun-sdk wheel (``rerun_cli/rerun``), run as a
subprocess. Headless screenshots run ``rerun --headless``: an offscreen viewer that needs no display (no X
server, no Xvfb), only a Vulkan driver; on a machine without a GPU that is Mesa's software rasteriser
``llvmpipe`` from the Debian package ``mesa-vulkan-drivers``. It is driven through rerun's (experimental,
0.41) ``ViewerClient``: open the files, wait until loaded, set the time cursor, save the screenshot.
"""

from __future__ import annotations

import importlib.util
import logging
import os
import shutil
import socket
import subprocess
import tempfile
import time
from pathlib import Path

from sgm_odometry.errors import DataError, RunError

log = logging.getLogger(__name__)

#: Every .rrd file starts with these bytes (``RRF`` + format version, e.g. ``RRF2``).
RRD_MAGIC = b"RRF"
#: The file name the run directory uses (``run_output``); preferred when a folder holds several .rrd files.
RUN_RECORDING_NAME = "recording.rrd"
#: The recording's main timeline (``viz.rerun_logger.TIMELINE``; not imported, this module stays light).
TIMELINE_NAME = "frame"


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
            found = sorted(f for f in p.glob("*.rrd") if ".part" not in f.name)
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


def recording_parts(rrd: Path) -> list[Path]:
    """``rrd`` and its continuation parts from resumed runs (``<stem>.part1.rrd``, ...), in order."""
    parts = [rrd]
    k = 1
    while (nxt := rrd.with_name(f"{rrd.stem}.part{k}{rrd.suffix}")).is_file():
        parts.append(nxt)
        k += 1
    return parts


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
    """The command line that opens ``rrd`` (and its resume parts) in the native viewer (or a web viewer)."""
    cmd = [str(rerun_executable())]
    if web:
        cmd.append("--web-viewer")
    return [*cmd, *(str(p) for p in recording_parts(rrd))]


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
        *(str(p) for p in recording_parts(rrd)),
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


def _failure_hint(output: str, returncode: int | None) -> str:
    if "render context" in output or "graphics adapter" in output or "No suitable adapter" in output:
        return "no Vulkan driver: install the Debian package mesa-vulkan-drivers (software rendering)"
    tail = [ln for ln in output.strip().splitlines() if ln.strip()][-1:] or ["no output"]
    return f"exit status {returncode}: {tail[0][:200]}"


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def render_screenshot(
    path: Path | str,
    png: Path | str,
    window_size: tuple[int, int] = (1280, 720),
    frame: int | None = None,
    timeout_s: float = 180.0,
) -> Path:
    """Render a run's recording (with its resume parts) headless to ``png``, in the recording's blueprint.

    Shows the last frame, or ``frame`` (a value of the ``frame`` timeline). Needs a Vulkan driver (software:
    ``mesa-vulkan-drivers``) but no display. Drives an offscreen ``rerun --headless`` viewer through rerun's
    ViewerClient and waits until every file is loaded before the screenshot (the viewer's own
    ``--screenshot-to`` may fire before a large recording has loaded; it is the fallback when the client API
    is unavailable). Raises ViewerError with the reason on failure.
    """
    rrd = find_recording(path)
    png = Path(png).resolve()
    if not png.parent.is_dir():
        raise RunError(f"{png.parent}: folder for the screenshot does not exist")
    if png.exists():
        png.unlink()
    try:
        from rerun.experimental import ViewerClient  # noqa: F401  (experimental in 0.41)
    except ImportError:
        if frame is not None:
            raise ViewerError("choosing the screenshot frame needs rerun's ViewerClient (rerun-sdk 0.41)") from None
        return _screenshot_cli(rrd, png, window_size, timeout_s)
    return _screenshot_client(rrd, png, window_size, frame, timeout_s)


def _viewer_env() -> dict[str, str]:
    env = dict(os.environ)
    # Warnings (e.g. "software rasteriser detected") would show as toasts over the rendered view.
    env.setdefault("RUST_LOG", "error")
    env.setdefault("RERUN_APP_ONLY", "true")  # no analytics opt-in banner in an automated run
    return env


def _screenshot_client(
    rrd: Path, png: Path, window_size: tuple[int, int], frame: int | None, timeout_s: float
) -> Path:
    from rerun.experimental import ViewerClient

    w, h = window_size
    port = _free_port()
    cmd = [
        str(rerun_executable()), "--headless", "--port", str(port), "--hide-welcome-screen",
        "--window-size", f"{int(w)}x{int(h)}",
    ]
    log.info("running %s", " ".join(cmd))
    deadline = time.monotonic() + timeout_s
    err_file = tempfile.TemporaryFile(mode="w+")  # a file, not a pipe: a chatty viewer must never block
    try:
        proc = subprocess.Popen(cmd, env=_viewer_env(), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err_file)
    except OSError as err:
        err_file.close()
        raise ViewerError(f"{cmd[0]}: cannot start the rerun viewer ({err.strerror})") from None
    try:
        client = None
        while client is None:
            if proc.poll() is not None:
                err_file.seek(0)
                err_text = err_file.read()
                raise ViewerError(f"{rrd}: headless rerun viewer failed ({_failure_hint(err_text, proc.returncode)})")
            if time.monotonic() > deadline:
                raise ViewerError(f"{rrd}: headless rerun viewer did not start within {timeout_s:.0f} s")
            try:
                client = ViewerClient(f"rerun+http://127.0.0.1:{port}/proxy")
                client.get_state()
            except Exception:  # not listening yet
                client = None
                time.sleep(0.1)
        try:
            client.open([str(p.resolve()) for p in recording_parts(rrd)])
            while client.get_state().loading:
                if time.monotonic() > deadline:
                    raise ViewerError(f"{rrd}: the viewer did not finish loading within {timeout_s:.0f} s")
                time.sleep(0.2)
            if frame is None:
                client.set_time(TIMELINE_NAME, play_state="following")
            else:
                client.set_time(TIMELINE_NAME, sequence=int(frame), play_state="paused")
            time.sleep(0.3)  # let the new time cursor settle for a paint
            client.save_screenshot(str(png))
        except ViewerError:
            raise
        except Exception as err:  # the client raises RuntimeError/ValueError with the viewer's message
            raise ViewerError(f"{rrd}: headless rerun screenshot failed ({err})") from None
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)
        err_file.close()
    if not png.is_file():
        raise ViewerError(f"{rrd}: the viewer reported a screenshot but {png} was not written")
    return png


def _screenshot_cli(rrd: Path, png: Path, window_size: tuple[int, int], timeout_s: float) -> Path:
    cmd = screenshot_command(rrd, png, window_size)
    log.info("running %s", " ".join(cmd))
    try:
        res = subprocess.run(
            cmd, env=_viewer_env(), capture_output=True, text=True, timeout=timeout_s, stdin=subprocess.DEVNULL
        )
    except subprocess.TimeoutExpired:
        raise ViewerError(f"{rrd}: headless rerun viewer did not finish the screenshot within {timeout_s:.0f} s") from None
    except OSError as err:
        raise ViewerError(f"{cmd[0]}: cannot start the rerun viewer ({err.strerror})") from None
    if res.returncode != 0 or not png.is_file():
        hint = _failure_hint((res.stderr or "") + (res.stdout or ""), res.returncode)
        raise ViewerError(f"{rrd}: headless rerun screenshot failed ({hint})")
    return png
