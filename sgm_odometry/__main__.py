"""``python -m sgm_odometry`` == ``sgm-odometry`` (the CLI entry point)."""

from sgm_odometry.cli.app import main

raise SystemExit(main())
