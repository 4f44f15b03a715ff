"""Any install works: every subpackage is in the wheel, the wheel carries the scenarios and models, and an
installed (non-editable) copy runs a scenario from another directory.

The reference is the file tree itself (every folder of ``vsc_robot/`` with an ``__init__.py``) and a real
wheel built by pip and installed into a new virtual environment, not the checkout the tests run from.
"""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import tomllib
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA_PACKAGES = {"vsc_robot._data.scenarios": "scenarios", "vsc_robot._data.mjcf": "assets/mjcf"}


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_pyproject_lists_every_subpackage_and_the_shipped_data():
    listed = set(_pyproject()["tool"]["setuptools"]["packages"])
    have = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "vsc_robot").rglob("__init__.py")}
    assert have - listed == set(), f"pyproject.toml's packages miss {sorted(have - listed)}: a wheel would lack them"
    assert listed - have == set(DATA_PACKAGES), f"pyproject.toml lists packages that are not folders: {sorted(listed - have)}"
    assert _pyproject()["tool"]["setuptools"]["package-dir"] == DATA_PACKAGES


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(out), str(ROOT)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    (whl,) = out.glob("vsc_robot-*.whl")
    return whl


@pytest.mark.slow
def test_the_wheel_carries_every_module_scenario_and_model(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for src in (ROOT / "vsc_robot").rglob("*.py"):
        assert str(src.relative_to(ROOT)) in names, f"{src.relative_to(ROOT)} is not in the wheel"
    for f in (ROOT / "scenarios").iterdir():
        if f.suffix in (".toml", ".csv"):
            assert f"vsc_robot/_data/scenarios/{f.name}" in names, f"scenarios/{f.name} is not in the wheel"
    for f in (ROOT / "assets" / "mjcf").glob("*.xml"):
        assert f"vsc_robot/_data/mjcf/{f.name}" in names, f"assets/mjcf/{f.name} is not in the wheel"


def _fresh_env_with_the_wheel(wheel: Path, where: Path) -> Path:
    """A new virtual environment holding the wheel, not the checkout; the dependencies come from this one.

    The dependencies are made visible through a ``.pth`` line (a plain path: the editable install's finder in
    this environment is not run), and this environment's other ``.pth`` files (cmeel's, which puts Pinocchio
    on the path) are copied. Installing the dependencies anew would download ~600 MB per test run.
    """
    env_dir = where / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    py = env_dir / "bin" / "python"
    new_site = Path(subprocess.check_output([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                                            text=True).strip())
    here_site = Path(sysconfig.get_paths()["purelib"])
    (new_site / "000-vsc-robot-test-deps.pth").write_text(f"{here_site}\n")
    for pth in here_site.glob("*.pth"):
        if "vsc_robot" not in pth.name and "editable" not in pth.name:
            (new_site / pth.name).write_text(pth.read_text())
    proc = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-compile", "-q",
                           "--target", str(new_site), str(wheel)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return py


@pytest.mark.slow
def test_an_installed_wheel_runs_a_scenario_from_another_directory(wheel, tmp_path):
    py = _fresh_env_with_the_wheel(wheel, tmp_path)
    cwd = tmp_path / "elsewhere"
    cwd.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["MUJOCO_GL"] = "egl"
    where = subprocess.run([str(py), "-c", "import vsc_robot, vsc_robot.shipped as s; print(vsc_robot.__file__); "
                            "print(s.SCENARIO_DIR); print(s.MJCF_DIR)"], cwd=cwd, env=env,
                           capture_output=True, text=True, timeout=120)
    assert where.returncode == 0, where.stderr[-2000:]
    pkg, scen_dir, mjcf_dir = where.stdout.split()
    assert str(ROOT) not in pkg and "_data" in scen_dir and "_data" in mjcf_dir, where.stdout
    listed = subprocess.run([str(py), "-m", "vsc_robot", "scenarios"], cwd=cwd, env=env,
                            capture_output=True, text=True, timeout=120)
    assert listed.returncode == 0 and "oh1994_two_link" in listed.stdout, listed.stderr[-2000:]
    ran = subprocess.run([str(py), "-m", "vsc_robot", "run", "ur5", "--duration", "0.05", "--window", "0,0.05"],
                         cwd=cwd, env=env, capture_output=True, text=True, timeout=600)
    assert ran.returncode == 0, ran.stdout[-2000:] + ran.stderr[-2000:]
    assert any((cwd / "runs").iterdir()), "the run wrote nothing under the working directory's runs/"
