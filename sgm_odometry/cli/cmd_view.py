"""``sgm-odometry view RUN_DIR|FILE.rrd``: open a run's rerun recording in the viewer, or render it headless."""

from __future__ import annotations

import argparse
from pathlib import Path

from sgm_odometry.cli.common import add_json_option, write_json


def _window_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT (e.g. 1280x720), got {text!r}") from None
    if not (64 <= w <= 8192 and 64 <= h <= 8192):
        raise argparse.ArgumentTypeError(f"window size {w}x{h} out of range (64..8192 per side)")
    return w, h


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("recording", type=Path, metavar="RUN_DIR|FILE.rrd", help="a run directory (its recording.rrd) or an .rrd file")
    p.add_argument(
        "--screenshot",
        type=Path,
        default=None,
        metavar="PNG",
        help="render the last frame headless to PNG and exit (no display needed; needs mesa-vulkan-drivers)",
    )
    p.add_argument("--window-size", type=_window_size, default=(1280, 720), metavar="WxH", help="viewer size for --screenshot")
    p.add_argument("--frame", type=int, default=None, metavar="N", help="frame shown by --screenshot (default: the last)")
    p.add_argument("--web", action="store_true", help="serve a web viewer (http://127.0.0.1:9090) instead of a native window")
    p.add_argument("--summary", action="store_true", help="print the recording's entities, rows and frame ranges and exit")
    add_json_option(p)


def run(args: argparse.Namespace) -> int:
    from sgm_odometry.viz import playback

    rrd = playback.find_recording(args.recording)
    if args.summary:
        return _summary(rrd, args.json)
    if args.screenshot is not None:
        png = playback.render_screenshot(rrd, args.screenshot, window_size=args.window_size, frame=args.frame)
        print(f"screenshot of {rrd} written to {png}")
        write_json(
            args.json,
            {"recording": str(rrd), "recording_bytes": rrd.stat().st_size, "screenshot": str(png)},
        )
        return 0
    write_json(args.json, {"recording": str(rrd), "recording_bytes": rrd.stat().st_size, "screenshot": None})
    return playback.open_viewer(rrd, web=args.web)


def _summary(rrd: Path, json_path: Path | None) -> int:
    from sgm_odometry.viz.recording_info import summarize_recording

    info = summarize_recording(rrd)
    frames = info.frames
    print(f"{rrd}: application {info.application_id}, {len(info.entities)} entities, {info.n_views} blueprint views, "
          f"{len(frames)} frames" + (f" ({frames[0]}..{frames[-1]})" if len(frames) else ""))
    print(f"{'entity':<48} {'rows':>7} {'static':>6} {'frames':>7}  first..last")
    for name in sorted(info.entities):
        e = info.entities[name]
        span = f"{e.frames[0]}..{e.frames[-1]}" if len(e.frames) else "-"
        print(f"{name:<48} {e.rows:>7} {e.static_rows:>6} {len(e.frames):>7}  {span}")
    write_json(
        json_path,
        {
            "recording": str(rrd),
            "recording_bytes": rrd.stat().st_size,
            "screenshot": None,
            "application_id": info.application_id,
            "frames": int(len(frames)),
            "blueprint_views": info.n_views,
            "entities": {
                k: {"rows": v.rows, "static_rows": v.static_rows, "frames": int(len(v.frames))}
                for k, v in sorted(info.entities.items())
            },
        },
    )
    return 0
