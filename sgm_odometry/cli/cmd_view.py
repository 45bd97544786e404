"""``sgm-odometry view``: rerun recordings and playback (issue 6)."""

from __future__ import annotations

import argparse

from sgm_odometry.cli.common import add_config_option, add_json_option, load_config_arg, not_available


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_config_option(p)
    add_json_option(p)


def run(args: argparse.Namespace) -> int:
    load_config_arg(args)
    return not_available("view", 6, "rerun recordings and playback is not built yet")
