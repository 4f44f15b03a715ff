"""docs/extending.md: its worked example, built from the document's own code, is one module and one registry
line, passes the part contracts and tracks with every law within the pair matrix's stated bounds.

The example runs in a copy of the package (the checkout is never modified) in a subprocess, so that the
registry line is really the only change.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "extending.md"


def _python_blocks(text: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def _package_with_the_example(where: Path) -> Path:
    """A copy of the package with the document's module and its registry line, nothing else changed."""
    module, registry_line = _python_blocks(DOC.read_text())[:2]
    pkg = where / "pkg"
    shutil.copytree(ROOT / "vsc_robot", pkg / "vsc_robot", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(ROOT / "scenarios", pkg / "scenarios")
    shutil.copytree(ROOT / "assets", pkg / "assets")
    (pkg / "vsc_robot" / "estimators" / "alpha_beta.py").write_text(module)
    reg = pkg / "vsc_robot" / "registry.py"
    text = reg.read_text()
    new = re.sub(r"ESTIMATOR_KINDS: tuple\[str, \.\.\.\] = \(.*?\)\n", registry_line.strip() + "\n", text, count=1,
                 flags=re.S)
    assert new != text and '"alpha_beta"' in new, "the document's registry line does not replace the list"
    reg.write_text(new)
    return pkg


CHILD = r"""
import json, sys
sys.meta_path[:] = [f for f in sys.meta_path if "editable" not in repr(f).lower()]  # not the checkout's finder
sys.path.insert(0, sys.argv[1])
import vsc_robot
assert vsc_robot.__file__.startswith(sys.argv[1]), vsc_robot.__file__
from vsc_robot import estimators, laws, metrics, scenario
from vsc_robot.errors import ScenarioError
from vsc_robot.run import simulate_scenario
args = json.loads(sys.argv[2])
out = {"kinds": list(estimators.KINDS), "errors": {}}
for law in laws.KINDS:
    s = scenario.load("oh1994_two_link", {**args["late"], "estimator.kind": "alpha_beta", "controller.law": law})
    m = metrics.compute(simulate_scenario(s), s)
    out["errors"][law] = max(m["tracking_error_max"])
# Its configuration: --set on its own table, written back as that table, a bad value named by its field.
s = scenario.load("oh1994_two_link", {"estimator.kind": "alpha_beta", "estimator.alpha_beta.alpha": 0.05})
out["config"] = s.to_dict()["estimator"]["alpha_beta"]
out["round_trip"] = scenario.from_dict(s.to_dict()) == s
try:
    from vsc_robot.build import build
    build(scenario.load("oh1994_two_link", {"estimator.kind": "alpha_beta", "estimator.alpha_beta.alpha": 3.0}))
except ScenarioError as exc:
    out["bad"] = str(exc)
try:
    scenario.load("oh1994_two_link", {"estimator.kind": "alpha_beta", "estimator.alpha_beta.gamma": 1.0})
except ScenarioError as exc:
    out["unknown"] = str(exc)
print(json.dumps(out))
"""


@pytest.mark.slow
def test_the_documents_alpha_beta_filter_is_one_module_and_one_registry_line_and_tracks_with_every_law(tmp_path):
    from test_testbed import BOUND, LATE  # the pair matrix's own bounds and window

    pkg = _package_with_the_example(tmp_path)
    env = {**os.environ, "MUJOCO_GL": "egl", "PYTHONPATH": ""}
    proc = subprocess.run([sys.executable, "-c", CHILD, str(pkg), json.dumps({"late": LATE})], env=env,
                          capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["kinds"][-1] == "alpha_beta"
    for law, err in out["errors"].items():
        assert err < BOUND[law], (law, err)
    assert out["config"] == {"alpha": 0.05, "beta": 0.0} and out["round_trip"]
    assert out["bad"] == "estimator.alpha_beta.alpha: must be in (0, 2) (got 3.0)"
    assert out["unknown"].startswith("estimator.alpha_beta.gamma: unknown field 'gamma'")


def test_the_document_has_the_module_and_the_registry_line():
    blocks = _python_blocks(DOC.read_text())
    assert "def update(k, st, mat, q_meas, qd_true, theta_d, theta_d_dot, d_model, e1_hat, e2_hat)" in blocks[0]
    assert '"alpha_beta")' in blocks[1]
