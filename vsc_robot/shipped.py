"""Where the shipped scenarios and MJCF models are, in a checkout and in an installed wheel.

The repository keeps them at the top (``scenarios/``, ``assets/mjcf/``), where the design card puts them;
a wheel or ``pip install .`` carries the same files as package data under ``vsc_robot/_data/`` (see
``pyproject.toml``'s ``package-dir``). The installed copy wins when it exists, so an installed package never
reads a ``scenarios/`` folder that merely happens to sit beside ``site-packages``; a checkout (and an editable
install of it) has no ``_data`` and reads the top-level folders.
"""

from __future__ import annotations

from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent
_CHECKOUT = _PACKAGE.parent


def _shipped(installed: str, checkout: str) -> Path:
    cand = _PACKAGE / "_data" / installed
    return cand if cand.is_dir() else _CHECKOUT / checkout


#: The shipped scenarios (``scenarios/*.toml`` and the files they name).
SCENARIO_DIR: Path = _shipped("scenarios", "scenarios")
#: The shipped MJCF models (``assets/mjcf/*.xml``).
MJCF_DIR: Path = _shipped("mjcf", "assets/mjcf")
