"""The command line: the main job with no arguments, flags, and one-line errors that write nothing."""

import json
import subprocess
import sys

import pytest

from vsc_robot import scenario
from vsc_robot.cli import main
from vsc_robot.run import run_name


def test_run_writes_metrics_and_recording(tmp_path, capsys):
    assert main(["run", "--duration", "0.5", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    run_dir = tmp_path / run_name(scenario.load("oh1994_two_link"), {"sim.duration": 0.5})
    m = json.loads((run_dir / "metrics.json").read_text())
    for key in ("tracking_error_max", "tracking_error_rms", "peak_velocity", "peak_velocity_estimate",
                "peak_torque", "saturated_fraction", "reaching_time", "torque_total_variation_per_s", "name",
                "eps", "mu", "payload", "seed"):
        assert key in m, key
    assert len(m["tracking_error_max"]) == 2 and m["eps"] == 0.005 and m["payload"] == 1.2
    assert (run_dir / "recording.rrd").stat().st_size > 10_000
    assert "tracking_error_max" in out and str(run_dir) in out
    assert not list(tmp_path.glob(".*tmp*"))


def test_flags_map_to_fields(tmp_path):
    assert main(["run", "--eps", "0.01", "--mu", "0.1", "--payload", "0.3", "--duration", "0.4", "--window",
                 "0.1,0.4", "--set", "seed=7", "--no-recording", "--out", str(tmp_path)]) == 0
    (run_dir,) = tmp_path.iterdir()
    m = json.loads((run_dir / "metrics.json").read_text())
    assert (m["eps"], m["mu"], m["payload"], m["seed"], m["window"]) == (0.01, 0.1, 0.3, 7, [0.1, 0.4])
    assert m["switching"] == "sat"


@pytest.mark.parametrize("argv, field", [
    (["--eps", "-1"], "estimator.eps"),
    (["--payload", "-0.5"], "plant.payload"),
    (["--set", "controller.control_dt=0.00015"], "controller.control_dt"),
    (["--set", "controller.bogus=1"], "controller.bogus"),
    (["--window", "3"], "--window"),
    (["--set", "noequals"], "--set"),
])
def test_bad_flags_one_line_error_nothing_written(tmp_path, argv, field, capsys):
    out = tmp_path / "out"
    assert main(["run", *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and field in err, err
    assert not out.exists()


def test_console_script_default_scenario_runs(tmp_path):
    # The README's main job, as a user types it (shortened horizon).
    proc = subprocess.run([sys.executable, "-m", "vsc_robot.cli", "run", "--duration", "0.2", "--no-recording",
                           "--out", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "oh1994_two_link" in proc.stdout


def test_design_subcommand_prints_report_and_writes_json(tmp_path, capsys):
    assert main(["design", "oh1994_two_link", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "M-matrix" in out and "beta" in out
    rep = json.loads((tmp_path / "design_oh1994_two_link.json").read_text())
    assert len(rep["design"]["beta"]) == 2


def test_infeasible_design_is_a_one_line_error(tmp_path, capsys):
    argv = ["design", "panda", "--set", "nominal.payload_min=0.0", "--set", "nominal.payload_max=1.0",
            "--out", str(tmp_path)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "M-matrix" in err and err.count("\n") == 0
    assert not list(tmp_path.iterdir())


def test_report_subcommand_on_a_run(tmp_path, capsys):
    assert main(["run", "--duration", "0.3", "--no-recording", "--out", str(tmp_path)]) == 0
    run_dir = tmp_path / run_name(scenario.load("oh1994_two_link"), {"sim.duration": 0.3})
    assert main(["report", str(run_dir)]) == 0
    assert len(list((run_dir / "figures").glob("*.png"))) >= 4
    assert main(["report", str(tmp_path / "nothing_here")]) == 2


def test_chapter_subcommands(tmp_path, capsys):
    assert main(["ch2", "--duration", "0.3", "--no-recording", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "case1" in out and "peak_abs_x2 (rad/s)" in out
    d = tmp_path / "oh1994_ch2_peaking"
    assert json.loads((d / "scenario.json").read_text())["sim"]["duration"] == 0.3  # --duration
    assert (d / "metrics.json").exists() and (d / "figures" / "fig2_6_x2_eps.png").exists()
    assert not list(d.glob("*.png"))  # the PNGs are in figures/, as `vsc-robot report` puts them
    assert main(["ch3", "--duration", "0.5", "--window", "0.25,0.5", "--no-recording", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "slope" in out and "peak_abs_y_dot (rad/s)" in out
    d = tmp_path / "ch3_sea_tracking"
    assert json.loads((d / "scenario.json").read_text())["sim"]["window"] == [0.25, 0.5]
    assert (d / "figures" / "ch3_signals.png").exists() and not list(d.glob("*.png"))
    assert main(["compare-ch2", "--set", "sim.duration=0.3", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "ch2_thesis" in out and "peak_torque (N m)" in out
    d = tmp_path / "oh1994_two_link_ch2_vs_ch4"
    assert (d / "figures" / "torque.png").exists() and not list(d.glob("*.png"))
    assert (d / "recording.rrd").stat().st_size > 10_000
