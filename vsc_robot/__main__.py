"""``python -m vsc_robot ...`` is ``vsc-robot ...`` (for an environment whose scripts folder is not on PATH)."""

import sys

from vsc_robot.cli import main

sys.exit(main())
