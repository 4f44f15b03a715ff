"""Writes assets/mjcf/{ur5,panda}.xml from the installed example-robot-data URDFs.

Usage: python scripts/make_arm_mjcf.py [ARM ...]   (default: all arms in vsc_robot.arms.ARMS)
"""

from __future__ import annotations

import sys

from vsc_robot import arms
from vsc_robot.models import MJCF_DIR


def main(names: list[str]) -> None:
    for name in names or sorted(arms.ARMS):
        out = MJCF_DIR / f"{name}.xml"
        out.write_text(arms.arm_mjcf(name))
        print(f"wrote {out}")


if __name__ == "__main__":
    main(sys.argv[1:])
