"""``python -m sgm_odometry`` == ``sgm-odometry``."""

import sys

from sgm_odometry.cli.app import main

sys.exit(main())
