"""Argument parsing and dispatch. Command modules register their arguments and a ``run(args) -> int``."""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

from sgm_odometry import __version__

# command name -> (module under sgm_odometry.cli, one-line help). Modules are imported only to run.
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("cmd_demo", "simulate the built-in route (if needed), run SLAM on it, evaluate vs GT and KISS-ICP"),
    "run": ("cmd_run", "run SLAM (DeepSGM odometry + loop closure + pose graph) on a KITTI-layout sequence"),
    "eval": ("cmd_eval", "evaluate trajectories against KITTI ground truth (devkit metric, ATE, RPE)"),
    "view": ("cmd_view", "play back a run's rerun recording"),
    "simulate": ("cmd_simulate", "generate a simulated KITTI/SemanticKITTI sequence"),
    "train": ("cmd_train", "train the DeepSGM matcher (or the segmenter)"),
    "segment": ("cmd_segment", "label bare scans with the built-in range-image segmenter (SemanticKITTI .label files)"),
    "bench": ("cmd_bench", "benchmarks: instances, pairs, slam, sim-realism"),
    "cache": ("cmd_cache", "list the training caches; --prune removes the stale ones (built by an older simulator)"),
    "dump-config": ("cmd_dump_config", "print the resolved configuration (defaults merged with --config)"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="sgm-odometry",
        description="LiDAR SLAM by deep semantic graph matching (DeepSGM) on KITTI-layout data.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv: debug)")
    parser.add_argument("--no-malloc-tuning", dest="malloc_tuning", action="store_false",
                        help="keep glibc's default malloc thresholds (by default the CLI fixes them at 32 / 64 MiB, "
                             "which makes per-scan torch inference ~15 %% faster; see sgm_odometry/malloc_tuning.py)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=module)
        _add_arguments(name, module, p)
    return parser


def _add_arguments(name: str, module: str, p: argparse.ArgumentParser) -> None:
    # Argument definitions live in a light module per command (no heavy imports at module level).
    mod = importlib.import_module(f"sgm_odometry.cli.{module}")
    mod.add_arguments(p)


def main(argv: Sequence[str] | None = None) -> int:
    from sgm_odometry.errors import SgmError

    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    if args.malloc_tuning:
        from sgm_odometry.malloc_tuning import tune_malloc

        tune_malloc()
    mod = importlib.import_module(f"sgm_odometry.cli.{args._module}")
    try:
        return int(mod.run(args) or 0)
    except SgmError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Exception as err:  # a bug, not a user error: one line unless -v asks for the traceback
        if args.verbose:
            raise
        print(f"internal error: {type(err).__name__}: {err} (run with -v for the traceback; please report it)",
              file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
