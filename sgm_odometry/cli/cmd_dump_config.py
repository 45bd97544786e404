"""``sgm-odometry dump-config [--config FILE]``: print the resolved configuration."""

from __future__ import annotations

import argparse

from sgm_odometry.cli.common import add_config_option, load_config_arg


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_config_option(p)


def run(args: argparse.Namespace) -> int:
    from sgm_odometry.config import dump_config

    print(dump_config(load_config_arg(args)), end="")
    return 0
