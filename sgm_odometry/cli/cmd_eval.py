"""``sgm-odometry eval``: offline evaluation (issue 7)."""

from __future__ import annotations

import argparse

from sgm_odometry.cli.common import add_config_option, add_json_option, load_config_arg, not_available


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_config_option(p)
    add_json_option(p)


def run(args: argparse.Namespace) -> int:
    load_config_arg(args)
    return not_available("eval", 7, "offline evaluation is not built yet")
