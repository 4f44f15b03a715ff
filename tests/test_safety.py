"""Nothing a user types deletes or loses their files; every OS failure is a one-line error (issue 9).

Each test names the fault class it covers. Faults are real where that is cheap (SIGKILL, SIGINT, flock
across processes, a directory made unwritable by dropping root's DAC capability); a full disk and the
Rerun writer's failure are injected by monkeypatching the write, as the issue allows.
"""

from __future__ import annotations

import csv
import errno
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from vsc_robot import outputs, scenario, sweep
from vsc_robot.cli import main
from vsc_robot.errors import OutputError, ScenarioError
from vsc_robot.trajectory import Trajectory

BASE = scenario.SCENARIO_DIR / "oh1994_two_link.toml"
ENV = {**os.environ, "MUJOCO_GL": "egl", "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
CLI = [sys.executable, "-m", "vsc_robot.cli"]


def tree(root: Path) -> dict[str, str]:
    """Every entry below root -> its content hash ("dir" for directories): what 'untouched' compares."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for d in dirnames:
            out[os.path.relpath(os.path.join(dirpath, d), root)] = "dir"
        for f in filenames:
            p = os.path.join(dirpath, f)
            out[os.path.relpath(p, root)] = hashlib.sha256(Path(p).read_bytes()).hexdigest()
    return out


def rname(overrides: dict) -> str:
    """The run directory name of the default scenario with these overrides (names carry a digest of them)."""
    from vsc_robot.run import run_name

    return run_name(scenario.load(BASE), overrides)


def one_line_error(capsys, needle: str) -> str:
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "Traceback" not in err and needle in err, err
    return err


def hidden(root: Path) -> list[str]:
    return sorted(p.name for p in root.iterdir() if p.name.startswith(".")) if root.is_dir() else []


def scenario_file(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    f = tmp_path / name
    f.write_text(text)
    return f


# =========================================================================== data loss: dangerous names

DANGEROUS = [".", "..", "a/b", "../escape", "", "x" * 201, ".hidden"]


@pytest.mark.parametrize("name", DANGEROUS)
def test_dangerous_run_names_are_refused_and_nothing_outside_is_touched(tmp_path, capsys, name):
    # The repro: name = ".." used to empty the parent of --out, "." the --out directory.
    (tmp_path / "parent" / "keep").mkdir(parents=True)
    (tmp_path / "parent" / "keep" / "f").write_text("user data")
    (tmp_path / "parent" / "out" / "earlier").mkdir(parents=True)
    (tmp_path / "parent" / "out" / "earlier" / "g").write_text("more user data")
    f = scenario_file(tmp_path, f"name = {json.dumps(name)}\n[sim]\nduration = 0.05\n", "dd.toml")
    before = tree(tmp_path / "parent")
    assert main(["run", str(f), "--no-recording", "--out", str(tmp_path / "parent" / "out")]) == 2
    one_line_error(capsys, "name")
    assert tree(tmp_path / "parent") == before


@pytest.mark.parametrize("name", DANGEROUS)
def test_the_writer_itself_refuses_dangerous_names(tmp_path, name):
    # Checked where the removal happens, not only in validate(): atomic_dir, which replaces directories.
    (tmp_path / "root").mkdir()
    (tmp_path / "keep").mkdir()
    (tmp_path / "keep" / "f").write_text("user data")
    before = tree(tmp_path)
    with pytest.raises(OutputError, match="name"):
        with outputs.atomic_dir(tmp_path / "root", name) as tmp:
            (tmp / "x").write_text("x")
    assert tree(tmp_path) == before


def test_the_remover_refuses_anything_but_its_own_temporaries(tmp_path):
    (tmp_path / "root" / "run").mkdir(parents=True)
    (tmp_path / "keep").mkdir()
    outside = tmp_path / f".run.tmp-{outputs._HOST}-1-0123abcd"  # a temporary's name, but not inside root
    outside.mkdir()
    for victim in (tmp_path / "keep", tmp_path / "root" / "run", tmp_path / "root" / ".." / "keep", outside):
        with pytest.raises(OutputError, match="refusing to remove"):
            outputs._remove_owned(victim, tmp_path / "root")
    assert (tmp_path / "keep").is_dir() and (tmp_path / "root" / "run").is_dir() and outside.is_dir()


def test_a_directory_vsc_robot_did_not_write_is_not_replaced(tmp_path, capsys):
    # A run named like a user's own directory ("Documents") must not replace it.
    user = tmp_path / "out" / "Documents"
    user.mkdir(parents=True)
    (user / "thesis.tex").write_text("years of work")
    f = scenario_file(tmp_path, 'name = "Documents"\n[sim]\nduration = 0.05\n')
    assert main(["run", str(f), "--no-recording", "--out", str(tmp_path / "out")]) == 2
    one_line_error(capsys, "did not write")
    assert (user / "thesis.tex").read_text() == "years of work" and hidden(tmp_path / "out") == []


def test_sweep_names_are_one_safe_component(tmp_path, capsys):
    before = tree(tmp_path)
    for bad in ("..", ".", "a/b"):
        assert main(["sweep", str(BASE), "--grid", "plant.payload=0,1", "--name", bad, "--out",
                     str(tmp_path / "o")]) == 2
        one_line_error(capsys, "--name")
    assert tree(tmp_path) == before


def test_long_override_lists_give_a_short_unique_run_name():
    from vsc_robot.run import run_name

    s = scenario.load(BASE)
    a = run_name(s, {"sim.window": [0.1] * 80})
    b = run_name(s, {"sim.window": [0.1] * 81})
    assert outputs.is_safe_name(a) and outputs.is_safe_name(b) and a != b


# =========================================================================== data loss: atomic replace


CRASH = """
import os, sys
from pathlib import Path
from vsc_robot import outputs
root, method, point = Path(sys.argv[1]), sys.argv[2], sys.argv[3]
if method == "rename":
    outputs._renameat2 = lambda src, dst, flags: False  # as on a system without renameat2
def crash(*args, **kwargs):
    os._exit(9)  # SIGKILL-like: no clean-up runs
if point == "before_publish":
    outputs._publish_dir = crash
elif method == "renameat2":
    outputs._remove_owned = crash  # first call after the exchange: the old run is under the temporary name
else:
    real = os.rename
    def rename(src, dst):
        real(src, dst)
        os._exit(9)  # after the old run moved away, before the new one moved in
    os.rename = rename
with outputs.atomic_dir(root, "run") as tmp:
    (tmp / "data.txt").write_text("new" * 1000)
"""


@pytest.mark.parametrize("method", ["renameat2", "rename"])
@pytest.mark.parametrize("point", ["before_publish", "between_steps"])
def test_a_crash_during_a_replace_leaves_the_old_run_readable(tmp_path, method, point):
    root = tmp_path / "runs"
    with outputs.atomic_dir(root, "run") as tmp:
        (tmp / "data.txt").write_text("old")
    proc = subprocess.run([sys.executable, "-c", CRASH, str(root), method, point], env=ENV, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 9, proc.stderr

    final = root / "run"
    if method == "rename" and point == "between_steps":
        # The final name is empty for an instant, but the old run is intact under .run.old-... ...
        (old,) = [p for p in root.iterdir() if ".old-" in p.name]
        assert (old / "data.txt").read_text() == "old" and outputs.verify_manifest(old) is None
        assert not final.exists()
    else:
        # ... and with the exchange the final name always holds a complete run: the old one or the new one.
        assert outputs.verify_manifest(final) is None
        assert (final / "data.txt").read_text() == ("new" * 1000 if point == "between_steps" else "old")
    # The next write (or any stale clean-up) puts things right: no temporaries, a complete run.
    outputs.remove_stale(root)
    assert hidden(root) == [] and outputs.verify_manifest(final) is None
    if method == "rename":
        assert (final / "data.txt").read_text() == "old"


def test_a_replace_is_one_exchange_readers_never_see_a_gap(tmp_path):
    if outputs._renameat2_fn is None:
        pytest.skip("no renameat2 here (the two-rename fallback runs)")
    root = tmp_path / "runs"
    with outputs.atomic_dir(root, "run") as tmp:
        (tmp / "data.txt").write_text("0")
    stop, seen = threading.Event(), []

    def reader():
        while not stop.is_set():
            try:
                seen.append((root / "run" / "data.txt").read_text())
            except OSError as exc:
                seen.append(exc)

    th = threading.Thread(target=reader)
    th.start()
    try:
        for k in range(1, 150):
            with outputs.atomic_dir(root, "run") as tmp:
                (tmp / "data.txt").write_text(str(k))
    finally:
        stop.set()
        th.join()
    assert outputs.last_replace_method() == "renameat2"
    errors = [s for s in seen if isinstance(s, Exception)]
    assert not errors, errors[:3]  # rmtree-then-rename would leave the name missing between the two
    assert len(seen) > 100 and hidden(root) == []


def test_an_error_while_writing_keeps_the_old_run(tmp_path):
    root = tmp_path / "runs"
    with outputs.atomic_dir(root, "run") as tmp:
        (tmp / "data.txt").write_text("old")
    with pytest.raises(ZeroDivisionError):
        with outputs.atomic_dir(root, "run") as tmp:
            (tmp / "data.txt").write_text("half")
            1 / 0
    assert (root / "run" / "data.txt").read_text() == "old" and hidden(root) == []


# =========================================================================== data loss: concurrent sweeps


def test_a_second_sweep_into_a_running_sweeps_directory_refuses_and_the_first_is_unharmed(tmp_path, capsys):
    out = tmp_path / "cc"
    argv = ["sweep", str(BASE), "--grid", "plant.payload=0:1.2:4", "--duration", "10",
            "--batch", "1", "--parallel", "1", "--no-recording", "--quiet", "--out", str(out), "--name", "cc"]
    first = subprocess.Popen([*CLI, *argv], env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lock = out / "sweeps" / "cc" / sweep.LOCK_NAME
    deadline = time.monotonic() + 120
    while first.poll() is None and time.monotonic() < deadline:
        if lock.is_file() and str(first.pid) in lock.read_text():
            break
        time.sleep(0.02)
    # The second is refused at once, with a message naming the first (pid and command), and runs nothing.
    rc = main(argv)
    still_running = first.poll() is None
    err = one_line_error(capsys, "in use by a running sweep")
    assert rc == 2 and f"pid {first.pid}" in err and "sweep" in err and still_running
    # The first finishes every run, with no false failure.
    stdout, stderr = first.communicate(timeout=300)
    assert first.returncode == 0, stderr
    rows = sweep.read_summary_csv(out / "sweeps" / "cc" / "summary.csv")
    assert [r["status"] for r in rows] == ["ok"] * 4
    assert hidden(out / "sweeps" / "cc" / "runs") == []


def test_a_killed_sweep_does_not_block_the_next(tmp_path):
    # The lock is the kernel's (flock): a holder killed with SIGKILL releases it.
    d = tmp_path / "s"
    d.mkdir()
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from vsc_robot.outputs import DirectoryLock; "
                               f"l = DirectoryLock({str(d)!r}, 'sweep s', {sweep.LOCK_NAME!r}); l.__enter__(); "
                               "print('locked', flush=True); time.sleep(120)"], env=ENV, stdout=subprocess.PIPE,
                              text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(OutputError, match=f"pid {holder.pid}"):
            with outputs.DirectoryLock(d, "sweep s", sweep.LOCK_NAME):
                pass
    finally:
        holder.kill()
        holder.wait()
    with outputs.DirectoryLock(d, "sweep s", sweep.LOCK_NAME):
        pass


def test_stale_temporaries_are_removed_only_for_dead_processes_of_this_host(tmp_path):
    root = tmp_path / "runs"
    root.mkdir()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    host = outputs._HOST
    names = {"dead": f".r.tmp-{host}-{dead.pid}-0123abcd", "live": f".r.tmp-{host}-{live.pid}-0123abcd",
             "other_host": f".r.tmp-{host}x-{dead.pid}-0123abcd", "mine": f".r.tmp-{host}-{os.getpid()}-0123abcd",
             "user_hidden": ".r.tmp-mine", "user": "r"}
    try:
        for n in names.values():
            (root / n).mkdir()
            (root / n / "f").write_text("x")
        removed = outputs.remove_stale(root)
    finally:
        live.kill()
        live.wait()
    assert [p.name for p in removed] == [names["dead"]]
    assert sorted(p.name for p in root.iterdir()) == sorted(v for k, v in names.items() if k != "dead")


def test_a_killed_runs_temporary_is_removed_by_a_later_run(tmp_path, capsys):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    out = tmp_path / "out"
    left = out / f".other_run.tmp-{outputs._HOST}-{dead.pid}-0123abcd"
    left.mkdir(parents=True)
    (left / "trajectory.npz").write_bytes(b"partial")
    assert main(["run", "--duration", "0.05", "--no-recording", "--out", str(out)]) == 0
    assert hidden(out) == []


# =========================================================================== data loss: SIGINT


def _wait_for(pred, timeout=120.0):
    deadline = time.monotonic() + timeout
    while not pred() and time.monotonic() < deadline:
        time.sleep(0.02)


def test_sigint_during_run_exits_130_with_one_line_and_writes_nothing(tmp_path):
    out = tmp_path / "out"
    proc = subprocess.Popen([*CLI, "run", "--duration", "60", "--no-recording", "--out", str(out)], env=ENV,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(3.0)  # imported, building or simulating
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert err.strip().count("\n") == 0 and "interrupted" in err and "Traceback" not in err, err
    assert not out.exists() or list(out.iterdir()) == []


def test_sigint_during_a_pool_sweep_keeps_complete_runs_only_and_stops_the_workers(tmp_path):
    out = tmp_path / "out"
    runs = out / "sweeps" / "sw" / "runs"

    def complete() -> set[str]:
        return {p.name for p in runs.iterdir() if not p.name.startswith(".")} if runs.is_dir() else set()

    # One short run, then long ones (~4 s each): when the short one is complete both workers are busy
    # with a long run. A terminal's Ctrl-C: SIGINT to the whole process group (the sweep and its workers).
    proc = subprocess.Popen([*CLI, "sweep", str(BASE), "--grid", "sim.duration=0.5,60,60.5,61", "--batch", "1",
                             "--parallel", "2", "--no-recording", "--quiet", "--out", str(out), "--name", "sw"],
                            env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    _wait_for(lambda: len(complete()) >= 1 or proc.poll() is not None)
    time.sleep(0.3)
    workers = _descendants(proc.pid)
    done_at_interrupt = complete()
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert err.strip().count("\n") == 0 and "resume" in err and "Traceback" not in err, err
    assert not (out / "sw" / "summary.csv").exists(), "finished before the interrupt"
    # The workers were stopped, not left to finish their runs; what is there is complete.
    assert complete() == done_at_interrupt == {rname({"sim.duration": 0.5})} and hidden(runs) == []
    for d in runs.iterdir():
        assert outputs.verify_manifest(d, sweep.RUN_FILES) is None, d
    _wait_for(lambda: not _alive(workers), 15)
    assert not _alive(workers)


def _interrupt(monkeypatch, module, attr, after=0):
    """Replaces module.attr by a wrapper that lets ``after`` calls through and then raises KeyboardInterrupt
    (having written a partial file where the wrapped function writes)."""
    real = getattr(module, attr)
    calls = []

    def wrapper(*args, **kwargs):
        calls.append(1)
        if len(calls) > after:
            for a in args:
                if isinstance(a, Path) and a.parent.exists():
                    target = a / "partial.png" if a.is_dir() else a
                    target.write_bytes(b"half-written")
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(module, attr, wrapper)


@pytest.mark.parametrize("command", ["run", "ch2", "ch3", "compare-ch2", "report", "design", "sweep"])
def test_sigint_while_writing_exits_130_with_one_line_and_leaves_nothing_half_written(tmp_path, monkeypatch,
                                                                                     capsys, command):
    from vsc_robot import design_report, report, run
    from vsc_robot.chapters import ch2, ch3

    out = tmp_path / "out"
    short = ["--set", "sim.duration=0.3"]
    if command == "run":
        _interrupt(monkeypatch, run, "write_recording")
        argv = ["run", *short, "--out", str(out)]
    elif command == "ch2":
        _interrupt(monkeypatch, ch2, "write_ch2_figures")
        argv = ["ch2", *short, "--out", str(out)]
    elif command == "ch3":
        _interrupt(monkeypatch, ch3, "_write_figures")
        argv = ["ch3", "--set", "sim.duration=0.5", "--set", "sim.window=[0.25,0.5]", "--out", str(out)]
    elif command == "compare-ch2":
        _interrupt(monkeypatch, ch2, "_arm_figure")
        argv = ["compare-ch2", *short, "--out", str(out)]
    elif command == "report":
        assert main(["run", *short, "--no-recording", "--out", str(out)]) == 0
        capsys.readouterr()
        out = out / rname({"sim.duration": 0.3})
        _interrupt(monkeypatch, report, "_save", after=2)
        argv = ["report", str(out)]
    elif command == "design":
        _interrupt(monkeypatch, design_report, "format_design_report")
        argv = ["design", "--out", str(out)]
    else:
        from vsc_robot import recording

        _interrupt(monkeypatch, recording, "write_sweep_recording")  # the overlay, after the summary
        argv = ["sweep", str(BASE), "--grid", "plant.payload=0,1.2", *short, "--parallel", "1", "--quiet",
                "--out", str(out), "--name", "sw"]
    before = tree(out) if out.exists() else {}
    assert main(argv) == 130
    one_line_error(capsys, "interrupted")
    after = tree(out) if out.exists() else {}
    if command == "sweep":  # the complete runs are kept (each verifies); no summary, no overlay
        new = {k for k in after if k not in before}
        assert not any(k.endswith(("sweep.rrd", "partial.png")) for k in new), new
        for d in (out / "sweeps" / "sw" / "runs").iterdir():
            assert outputs.verify_manifest(d) is None
        assert hidden(out / "sweeps" / "sw" / "runs") == []
    elif command == "report":
        assert after == before  # no figures/ directory at all
    else:
        assert after == before == {}  # at most the empty --out directory itself


# =========================================================================== data loss: resume verifies


def test_resume_redoes_a_run_whose_files_do_not_match_their_manifest(tmp_path):
    grid = [("plant.payload", [0.0, 0.6, 1.2])]
    over = {"sim.duration": 0.3, "sim.window": [0.1, 0.3]}
    first = sweep.sweep(BASE, grid=grid, overrides=over, out_root=tmp_path, name="r", parallel=1, record=True,
                        progress=False)
    runs = tmp_path / "sweeps" / "r" / "runs"
    npz = runs / first.outcomes[0].name / "trajectory.npz"
    npz.write_bytes(npz.read_bytes()[: npz.stat().st_size // 2])  # truncated: the overlay used to crash on it
    rrd = runs / first.outcomes[1].name / "recording.rrd"
    data = bytearray(rrd.read_bytes())
    data[len(data) // 2] ^= 0xFF  # same size, one byte flipped
    rrd.write_bytes(bytes(data))
    again = sweep.sweep(BASE, grid=grid, overrides=over, out_root=tmp_path, name="r", parallel=1, record=True,
                        progress=False)
    assert [o.skipped for o in again.outcomes] == [False, False, True]
    assert again.n_failed == 0 and (tmp_path / "sweeps" / "r" / "sweep.rrd").is_file()
    Trajectory.load(npz)  # redone: whole again
    for o in again.outcomes:
        assert outputs.verify_manifest(runs / o.name) is None


# =========================================================================== OS failures: one line, exit 2


def test_out_is_a_file_is_a_one_line_error(tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("keep")
    for out in (f, f / "sub"):
        for cmd in (["run"], ["ch2"], ["sweep", str(BASE), "--grid", "plant.payload=0,1"]):
            assert main([*cmd, "--out", str(out)]) == 2
            one_line_error(capsys, "is a file")
    assert f.read_text() == "keep"


def _unwritable(cmd: list[str]) -> list[str]:
    """The command run without the right to write where permission bits forbid it (root: drop the capability)."""
    if os.geteuid() != 0:
        return cmd
    if shutil.which("setpriv") is None:
        pytest.skip("running as root and no setpriv to drop CAP_DAC_OVERRIDE")
    return ["setpriv", "--bounding-set=-dac_override,-dac_read_search", *cmd]


def test_unwritable_out_is_refused_before_simulating(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        # 1000 s would take minutes to simulate: the error coming back quickly shows it was checked first.
        proc = subprocess.run(_unwritable([*CLI, "run", "--duration", "1000", "--no-recording", "--out",
                                           str(ro / "x")]), env=ENV, capture_output=True, text=True, timeout=60)
    finally:
        ro.chmod(0o755)
    assert proc.returncode == 2, proc.stderr
    err = proc.stderr.strip()
    assert err.count("\n") == 0 and "not writable" in err and "Traceback" not in err, err
    assert list(ro.iterdir()) == []


def _enospc(*args, **kwargs):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


@pytest.mark.parametrize("fault", ["disk_full", "rerun_writer"])
def test_a_write_failure_is_one_line_and_keeps_the_previous_run(tmp_path, monkeypatch, capsys, fault):
    from vsc_robot import recording

    out = tmp_path / "out"
    argv = ["run", "--duration", "0.2", "--out", str(out)]
    assert main(argv) == 0
    capsys.readouterr()
    run_dir = out / rname({"sim.duration": 0.2})
    before = tree(out)
    if fault == "disk_full":
        monkeypatch.setattr(Trajectory, "save", _enospc)
        needle = "No space left on device"
    else:
        def dead_writer(*args, **kwargs):
            raise RuntimeError("File-writer thread shut down prematurely")

        monkeypatch.setattr(recording, "write_run_recording", dead_writer)
        needle = "File-writer thread shut down prematurely"
    assert main(argv) == 2
    one_line_error(capsys, needle)
    assert tree(out) == before and outputs.verify_manifest(run_dir) is None


def test_disk_full_stops_a_sweep_with_one_line_and_resume_finishes_it(tmp_path, monkeypatch, capsys):
    real, calls = Trajectory.save, []

    def save(self, path):
        calls.append(path)
        if len(calls) > 1:
            _enospc()
        real(self, path)

    monkeypatch.setattr(Trajectory, "save", save)
    argv = ["sweep", str(BASE), "--grid", "plant.payload=0,0.6,1.2", "--set", "sim.duration=0.2", "--batch", "1",
            "--parallel", "1", "--no-recording", "--quiet", "--out", str(tmp_path), "--name", "full"]
    assert main(argv) == 2
    one_line_error(capsys, "No space left on device")
    runs = tmp_path / "sweeps" / "full" / "runs"
    assert not (tmp_path / "sweeps" / "full" / "summary.csv").exists() and hidden(runs) == []
    assert len(list(runs.iterdir())) == 1 and len(calls) == 2  # stopped at the first failure
    monkeypatch.setattr(Trajectory, "save", real)
    assert main(argv) == 0
    assert "3 runs (2 executed, 1 reused), 0 failed" in capsys.readouterr().out


def test_disk_full_writing_the_summary_is_one_line(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(csv.DictWriter, "writerows", _enospc)
    assert main(["sweep", str(BASE), "--grid", "plant.payload=0", "--set", "sim.duration=0.1", "--parallel", "1",
                 "--no-recording", "--quiet", "--out", str(tmp_path), "--name", "s"]) == 2
    one_line_error(capsys, "summary.csv")
    d = tmp_path / "sweeps" / "s"
    assert not (d / "summary.csv").exists() and hidden(d) == [sweep.LOCK_NAME]


@pytest.mark.parametrize("kind", ["binary", "directory", "empty", "device"])
def test_a_scenario_that_is_not_a_toml_file_is_a_one_line_error(tmp_path, capsys, kind):
    if kind == "binary":
        path = tmp_path / "b.toml"
        path.write_bytes(bytes(range(256)))
    elif kind == "directory":
        path = tmp_path / "runs" / "oh1994_two_link"
        path.mkdir(parents=True)
    elif kind == "empty":
        path = tmp_path / "e.toml"
        path.write_text("# nothing\n")
    else:
        path = Path("/dev/zero")
    assert main(["run", str(path), "--out", str(tmp_path / "o")]) == 2
    one_line_error(capsys, str(path))
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("xml, needle", [
    ("<mujoco><worldbody>", "not well-formed XML"),
    ("<html><body/></html>", "not an MJCF model"),
    ("<mujoco><worldbody><body name='payload'><bogus/></body></worldbody></mujoco>", "not a valid MJCF model"),
    ("<mujoco><worldbody/><actuator><motor joint='nope'/></actuator></mujoco>", "not a valid MJCF model"),
])
def test_a_broken_or_foreign_model_file_is_a_one_line_error(tmp_path, capsys, xml, needle):
    (tmp_path / "m.xml").write_text(xml)
    assert main(["run", "--set", f"plant.model={tmp_path / 'm.xml'}", "--out", str(tmp_path / "o")]) == 2
    one_line_error(capsys, "plant.model")
    assert not (tmp_path / "o").exists()


def test_a_model_name_does_not_leave_the_model_folder(tmp_path, monkeypatch):
    from vsc_robot import models

    monkeypatch.chdir(tmp_path)  # where ../mjcf/two_link.xml does not exist
    with pytest.raises(ScenarioError, match="plant.model"):
        models.model_path("../mjcf/two_link")
    assert models.model_path("two_link") == models.MJCF_DIR / "two_link.xml"


def test_a_log_that_cannot_fit_in_memory_is_refused_with_the_size(tmp_path, capsys):
    t0 = time.perf_counter()
    assert main(["run", "--duration", "1e6", "--out", str(tmp_path / "o")]) == 2
    err = one_line_error(capsys, "sim.duration")
    assert "of memory" in err and "TiB" in err and time.perf_counter() - t0 < 30
    assert main(["sweep", str(BASE), "--grid", "plant.payload=0,1", "--duration", "1e6", "--out",
                 str(tmp_path / "o")]) == 2
    one_line_error(capsys, "of memory")
    assert not (tmp_path / "o").exists()


def test_report_on_damaged_inputs_is_one_line_and_writes_nothing(tmp_path, capsys):
    assert main(["run", "--duration", "0.1", "--no-recording", "--out", str(tmp_path)]) == 0
    capsys.readouterr()
    run_dir = tmp_path / rname({"sim.duration": 0.1})
    npz = run_dir / "trajectory.npz"
    npz.write_bytes(npz.read_bytes()[:1000])
    assert main(["report", str(run_dir)]) == 2
    one_line_error(capsys, "trajectory.npz")
    assert not (run_dir / "figures").exists()
    junk = tmp_path / "junk"
    junk.mkdir()
    for content in (b"\x00\xff\xfe binary", b"a,b\n1,2\n", b"run,status\n"):
        (junk / "summary.csv").write_bytes(content)
        assert main(["report", str(junk)]) == 2
        one_line_error(capsys, "summary.csv")
        assert sorted(p.name for p in junk.iterdir()) == ["summary.csv"]  # no figures/, no fits.json


# =========================================================================== smaller


def _descendants(pid: int) -> list[int]:
    children: dict[int, list[int]] = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                ppid = int(Path(f"/proc/{d}/stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(d))
    out, todo = [], [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


def _alive(pids: list[int]) -> list[int]:
    alive = []
    for p in pids:
        try:
            if Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z":
                alive.append(p)
        except OSError:
            pass
    return alive


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
@pytest.mark.parametrize("start", ["fork", "forkserver"])
def test_pool_workers_die_with_a_sweep_killed_by_sigkill(tmp_path, start):
    # With rerun imported the pool uses a forkserver, whose workers are not the sweep's children.
    pre = "import rerun; " if start == "forkserver" else ""
    code = pre + "import sys; from vsc_robot.cli import main; sys.exit(main(sys.argv[1:]))"
    out = tmp_path / "o"
    proc = subprocess.Popen([sys.executable, "-c", code, "sweep", str(BASE), "--grid", "plant.payload=0:1.2:4",
                             "--duration", "30", "--batch", "1", "--parallel", "2", "--no-recording", "--quiet",
                             "--out", str(out), "--name", "k"], env=ENV, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        _wait_for(lambda: len(_descendants(proc.pid)) >= 2 + 2 * (start == "forkserver"), 60)
        time.sleep(1.0)  # the workers are busy simulating
        workers = _descendants(proc.pid)
    finally:
        proc.kill()
        proc.wait()
    assert workers
    _wait_for(lambda: not _alive(workers), 15)
    left = _alive(workers)
    for p in left:
        os.kill(p, signal.SIGKILL)
    assert not left
    assert hidden(out / "k" / "runs") == []  # they removed their temporaries on the way out


def test_a_negative_window_reaches_the_validator(tmp_path, capsys):
    assert main(["run", "--window", "-1,0.3", "--out", str(tmp_path / "o")]) == 2
    one_line_error(capsys, "sim.window")
    assert main(["run", "--eps", "-1e-3", "--out", str(tmp_path / "o")]) == 2
    one_line_error(capsys, "estimator.eps: must be in")  # (formerly controller.eps)


# =========================================================================== relatives found along the way


def test_report_does_not_replace_a_run_or_a_users_directory_with_figures(tmp_path, capsys):
    assert main(["run", "--duration", "0.1", "--no-recording", "--out", str(tmp_path)]) == 0
    capsys.readouterr()
    run_dir = tmp_path / rname({"sim.duration": 0.1})
    mine = tmp_path / "pictures"
    mine.mkdir()
    (mine / "holiday.jpg").write_bytes(b"jpeg")
    before = tree(tmp_path)
    for out in (run_dir, tmp_path, mine):  # the run itself, the directory holding it, a user's directory
        assert main(["report", str(run_dir), "--out", str(out)]) == 2
        one_line_error(capsys, "left alone")
    assert tree(tmp_path) == before
    assert main(["report", str(run_dir), "--out", str(tmp_path / "figs")]) == 0  # a new directory is fine
    assert main(["report", str(run_dir), "--out", str(tmp_path / "figs")]) == 0  # and replacing its own


def test_a_sweep_and_a_run_of_the_same_name_land_in_different_directories(tmp_path, capsys):
    # A sweep never shares a directory with a single run: runs go to OUT/<name>/, sweeps to OUT/sweeps/<name>/.
    assert main(["run", "--duration", "0.05", "--no-recording", "--out", str(tmp_path)]) == 0
    capsys.readouterr()
    run_dir = tmp_path / rname({"sim.duration": 0.05})
    before = tree(run_dir)
    assert main(["sweep", str(BASE), "--grid", "plant.payload=0,1", "--set", "sim.duration=0.05", "--out",
                 str(tmp_path), "--name", rname({"sim.duration": 0.05}), "--quiet"]) == 0
    assert tree(run_dir) == before
    assert (tmp_path / "sweeps" / rname({"sim.duration": 0.05}) / "summary.csv").is_file()
    # A run may not take the sweeps' folder name.
    f = tmp_path / "s.toml"
    f.write_text('name = "sweeps"\n[sim]\nduration = 0.05\n')
    assert main(["run", str(f), "--no-recording", "--out", str(tmp_path)]) == 2
    one_line_error(capsys, "reserved")


def test_chapter_scenarios_with_dangerous_names_are_refused_before_simulating(tmp_path, monkeypatch, capsys):
    from vsc_robot.chapters import ch2, ch3

    def must_not_simulate(*args, **kwargs):
        raise AssertionError("simulated before checking the output")

    monkeypatch.setattr(ch2, "simulate_design", must_not_simulate)
    monkeypatch.setattr(ch3, "simulate_ch3", must_not_simulate)
    for cmd in (["ch2", "--set", "name=.."], ["ch3", "--set", "name=."]):
        assert main([*cmd, "--out", str(tmp_path / "o")]) == 2
        one_line_error(capsys, "is not letters, digits")
    assert not (tmp_path / "o").exists() or list((tmp_path / "o").iterdir()) == []


def test_a_huge_file_given_as_scenario_is_refused_without_reading_it(tmp_path, capsys):
    big = tmp_path / "big.toml"
    with open(big, "wb") as f:
        f.truncate(200 * 2**20)  # sparse: costs no disk
    assert main(["run", str(big), "--out", str(tmp_path / "o")]) == 2
    one_line_error(capsys, "MiB")


def test_stdout_closed_early_is_not_a_traceback(tmp_path):
    r, w = os.pipe()
    os.close(r)  # like `vsc-robot run | head -0`
    try:
        proc = subprocess.run([*CLI, "run", "--duration", "0.05", "--no-recording", "--out", str(tmp_path)],
                              env=ENV, stdout=w, stderr=subprocess.PIPE, text=True, timeout=120)
    finally:
        os.close(w)
    assert proc.returncode == 141 and proc.stderr == "", proc.stderr
    assert outputs.verify_manifest(tmp_path / rname({"sim.duration": 0.05})) is None  # the run is kept


# =========================================================================== issue 23: no file outside touched
# through a link or a manifest, no experiment replaced by a name clash, every controller stoppable, every input
# refused before it costs memory. Each test names its case; each fails on the code before the fix (checked).

FAST = ["--set", "sim.duration=0.05", "--no-recording"]


def _sweep_argv(out: Path, *extra: str) -> list[str]:
    return ["sweep", str(BASE), "--grid", "plant.payload=0,1.2", "--keep", "metrics", "--set", "sim.duration=0.05",
            "--parallel", "1", "--quiet", "--out", str(out), *extra]


@pytest.mark.parametrize("link", ["symlink", "hardlink"])
def test_the_sweep_lock_is_never_written_through_a_link(tmp_path, capsys, link):
    notes = tmp_path / "notes.txt"
    notes.write_text("my notes\n")
    d = tmp_path / "out" / "sweeps" / "keep"
    d.mkdir(parents=True)
    (os.symlink if link == "symlink" else os.link)(notes, d / sweep.LOCK_NAME)
    assert main(_sweep_argv(tmp_path / "out", "--name", "keep")) == 2
    one_line_error(capsys, sweep.LOCK_NAME)
    assert notes.read_text() == "my notes\n" and sorted(os.listdir(d)) == [sweep.LOCK_NAME]


@pytest.mark.parametrize("where", ["runs", "sweeps"])
def test_a_sweep_never_writes_through_a_linked_runs_or_sweeps_directory(tmp_path, capsys, where):
    user = tmp_path / "userdir"
    user.mkdir()
    out = tmp_path / "out"
    if where == "runs":
        (out / "sweeps" / "keep").mkdir(parents=True)
        os.symlink(user, out / "sweeps" / "keep" / "runs")
    else:
        out.mkdir()
        os.symlink(user, out / "sweeps")
    assert main(_sweep_argv(out, "--name", "keep")) == 2
    one_line_error(capsys, "symbolic link")
    assert list(user.iterdir()) == []


def test_resume_never_opens_a_manifest_entry_outside_the_run(tmp_path):
    run_dir = tmp_path / "out" / "r"
    with outputs.atomic_dir(tmp_path / "out", "r") as tmp:
        (tmp / "metrics.json").write_text("{}")
    outside = tmp_path / "secret.txt"
    outside.write_text("not the run's")
    digest = hashlib.sha256(outside.read_bytes()).hexdigest()
    m = json.loads((run_dir / "manifest.json").read_text())
    # Entries that resolve outside, with the outside file's real size and hash: the old check opened and
    # hashed them, and found the run "complete".
    for rel in ("../../secret.txt", str(outside), "./../../secret.txt", "a/../../../secret.txt"):
        bad = {**m, "files": {**m["files"], rel: {"bytes": outside.stat().st_size, "sha256": digest}}}
        (run_dir / "manifest.json").write_text(json.dumps(bad))
        assert "not a plain path" in (outputs.verify_manifest(run_dir) or ""), rel
    # A link planted in the run, pointing outside, with the right size and hash: not followed either.
    (run_dir / "manifest.json").write_text(json.dumps(m))
    (run_dir / "metrics.json").unlink()
    os.symlink(outside, run_dir / "metrics.json")
    m["files"]["metrics.json"] = {"bytes": outside.stat().st_size, "sha256": digest}
    (run_dir / "manifest.json").write_text(json.dumps(m))
    assert "symbolic link" in (outputs.verify_manifest(run_dir) or "")


def test_a_rerun_never_deletes_a_users_file_in_the_runs_figures(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", *FAST, "--out", str(out)]) == 0
    run_dir = out / rname({"sim.duration": 0.05})
    assert main(["report", str(run_dir)]) == 0
    (run_dir / "figures" / "my_notes.txt").write_text("x")
    capsys.readouterr()
    before = tree(out)
    assert main(["run", *FAST, "--out", str(out)]) == 2
    one_line_error(capsys, "figures/my_notes.txt")
    assert tree(out) == before


def test_a_killed_reports_temporary_and_the_default_export_are_the_tools_own(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", *FAST, "--out", str(out)]) == 0
    run_dir = out / rname({"sim.duration": 0.05})
    # kill -9 of `report` leaves its temporary figure directory in the run directory.
    (run_dir / f".figures.tmp-{outputs._HOST}-999999999-0123abcd").mkdir()
    (run_dir / f".figures.tmp-{outputs._HOST}-999999999-0123abcd" / "fig.png").write_bytes(b"png")
    assert main(["export", str(run_dir)]) == 0  # writes RUN/trajectory.csv
    assert main(["run", *FAST, "--out", str(out)]) == 0
    assert sorted(p.name for p in run_dir.iterdir()) == ["manifest.json", "metrics.json", "scenario.json",
                                                           "trajectory.npz"]
    # A user's edit makes the export the user's: then it is left alone.
    assert main(["export", str(run_dir)]) == 0
    with open(run_dir / "trajectory.csv", "a") as f:
        f.write("# my note\n")
    capsys.readouterr()
    assert main(["run", *FAST, "--out", str(out)]) == 2
    one_line_error(capsys, "trajectory.csv")


def test_names_of_different_experiments_never_collide():
    from vsc_robot.run import run_name

    s = scenario.load(BASE)
    pairs = [({"plant.payload": 0.6}, {"nominal.payload": 0.6}),
             ({"estimator.eps": 0.005000001}, {"estimator.eps": 0.005000004}),
             ({"sim.window": [0.1] * 80}, {"sim.window": [0.1] * 81})]
    for a, b in pairs:
        na, nb = run_name(s, a), run_name(s, b)
        assert na != nb and outputs.is_safe_name(na) and outputs.is_safe_name(nb), (na, nb)
    assert run_name(s, {"plant.payload": 0.6}).startswith("oh1994_two_link__payload=0.6-")
    assert run_name(s) == "oh1994_two_link"  # the README's `vsc-robot run` writes runs/oh1994_two_link/


def test_two_eps_that_print_alike_keep_two_runs(tmp_path, capsys):
    for eps in ("0.005000001", "0.005000004"):
        assert main(["run", *FAST, "--eps", eps, "--out", str(tmp_path)]) == 0
    assert len([p for p in tmp_path.iterdir() if "eps=0.005" in p.name]) == 2


def test_the_readmes_two_command_line_sweeps_keep_both_results(tmp_path, capsys):
    first = [*_sweep_argv(tmp_path)]
    second = ["sweep", str(BASE), "--grid", "estimator.eps=0.02,0.01", "--keep", "metrics", "--set",
              "sim.duration=0.05", "--parallel", "1", "--quiet", "--out", str(tmp_path)]
    third = [*_sweep_argv(tmp_path), "--set", "sensor.noise_std=1e-3"]  # same grid, another --set
    for argv in (first, second, third):
        assert main(argv) == 0
    dirs = sorted((tmp_path / "sweeps").iterdir())
    assert len(dirs) == 3 and all((d / "summary.csv").is_file() for d in dirs), dirs
    assert all(d.name.startswith("oh1994_two_link__") for d in dirs)
    assert main(first) == 0 and "2 reused" in capsys.readouterr().out  # the same command resumes its own


def test_another_configuration_into_a_named_sweep_directory_is_refused_naming_name(tmp_path, capsys):
    assert main(_sweep_argv(tmp_path, "--name", "mine")) == 0
    d = tmp_path / "sweeps" / "mine"
    before = tree(d)
    capsys.readouterr()
    for extra in (["--set", "sensor.noise_std=1e-3"], ["--set", "sim.window=[0,0.04]"]):
        assert main([*_sweep_argv(tmp_path, "--name", "mine"), *extra]) == 2
        one_line_error(capsys, "--name")
    assert main(["sweep", str(BASE), "--grid", "plant.payload=0,0.6", "--keep", "metrics", "--set",
                 "sim.duration=0.05", "--parallel", "1", "--quiet", "--out", str(tmp_path), "--name", "mine"]) == 2
    one_line_error(capsys, "grid")
    assert tree(d) == before
    cfg = json.loads((d / "sweep.json").read_text())["config"]
    assert cfg["grid"] == [["plant.payload", [0.0, 1.2]]] and cfg["scenario"]["sim"]["duration"] == 0.05


CONTROLLER = """
import numpy as np
def make(scenario):
    return lambda t, q_meas: np.zeros(len(q_meas))
"""


def test_two_controllers_named_make_in_different_files_keep_two_run_directories(tmp_path, capsys):
    for f in ("a.py", "b.py"):
        (tmp_path / f).write_text(CONTROLLER)
        assert main(["run", *FAST, "--controller", str(tmp_path / f) + ":make", "--out", str(tmp_path / "o")]) == 0
    names = sorted(p.name for p in (tmp_path / "o").iterdir())
    assert len(names) == 2 and "controller=a.make" in names[0] and "controller=b.make" in names[1], names


def test_advise_never_replaces_a_users_file_nor_writes_into_a_run_directory(tmp_path, capsys):
    from vsc_robot import advise

    argv = ["advise", "--duration", "0.05", "--window", "0,0.05", "--points", "2", "--parallel", "1", "--quiet"]
    d = advise.plan_advice(BASE, {}, out_root=tmp_path, duration=0.05, window=(0.0, 0.05), points=2).out_dir
    d.mkdir()
    (d / "advice.json").write_text('{"mine": true}')
    assert main([*argv, "--out", str(tmp_path)]) == 2
    one_line_error(capsys, "advice.json")
    assert (d / "advice.json").read_text() == '{"mine": true}' and sorted(os.listdir(d)) == ["advice.json"]
    shutil.rmtree(d)
    # A run directory of the same name (a scenario named advise_...): left alone, not written into.
    f = scenario_file(tmp_path, f'name = "{d.name}"\n[sim]\nduration = 0.05\n')
    assert main(["run", str(f), "--no-recording", "--out", str(tmp_path)]) == 0
    before = tree(d)
    capsys.readouterr()
    assert main([*argv, "--out", str(tmp_path)]) == 2
    one_line_error(capsys, "run output")
    assert tree(d) == before


SECRET = "root:x:0:0:SECRET-LINE-do-not-print:/root:/bin/bash"


@pytest.mark.parametrize("kind", ["text", "etc_passwd", "fifo", "dev_zero", "numbers"])
def test_a_scenarios_path_file_is_read_only_if_regular_and_no_error_quotes_it(tmp_path, capsys, kind):
    target = {"etc_passwd": "/etc/passwd", "dev_zero": "/dev/zero"}.get(kind, str(tmp_path / "t.csv"))
    if kind == "text":
        Path(target).write_text(f"t,q1,q2\n{SECRET}\n0,1,2\n")
    elif kind == "numbers":
        Path(target).write_text("t,q1,q2\n0,1,2\n0.5,1,2\n0.1234567,3.1415926,2\n")  # times not increasing
    elif kind == "fifo":
        os.mkfifo(target)
    f = scenario_file(tmp_path, f'name = "pf"\n[path]\nkind = "spline"\nfile = "{target}"\n[sim]\nduration = 0.05\n')
    t0 = time.monotonic()
    assert main(["run", str(f), "--no-recording", "--out", str(tmp_path / "o")]) == 2
    err = one_line_error(capsys, "path.file")
    assert time.monotonic() - t0 < 10  # a FIFO or /dev/zero is refused by its type, never read
    assert "SECRET" not in err and "root:" not in err and "3.1415926" not in err and "0.1234567" not in err, err
    if kind == "etc_passwd":  # not a line of it, nor a field of one
        fields = {f for line in Path(target).read_text().splitlines() for f in line.split(":") if len(f) > 3}
        assert not [f for f in fields if f in err.split("path.file: /etc/passwd:", 1)[-1]], err
    assert not (tmp_path / "o").exists()


def test_wall_timeout_stops_a_stuck_compiled_controller(tmp_path, capsys):
    (tmp_path / "stuck.py").write_text(STUCK)
    t0 = time.monotonic()
    assert main(["run", *FAST, "--set", "sim.duration=0.3", "--controller", f"{tmp_path / 'stuck.py'}:make",
                 "--wall-timeout", "2", "--out", str(tmp_path / "o")]) == 2
    one_line_error(capsys, "--wall-timeout")
    assert time.monotonic() - t0 < 30
    assert not (tmp_path / "o").exists() or list((tmp_path / "o").iterdir()) == []
    assert main(["run", *FAST, "--wall-timeout", "0", "--out", str(tmp_path / "o")]) == 2
    one_line_error(capsys, "--wall-timeout")


STUCK = """
import numba, numpy as np

@numba.njit
def spin(x):
    i = 0
    while x > 0:  # forever, in compiled code: no bytecode runs, no Python signal handler either
        i += 1
        if i < 0:
            x = -x
    return x

def make(scenario):
    def controller(t, q_meas):
        if t > 0.005:
            spin(1.0)
        return np.zeros(len(q_meas))
    return controller

def swallow(scenario):
    def controller(t, q_meas):
        while True:
            try:
                time_passes = sum(range(1000))
            except BaseException:  # swallows KeyboardInterrupt too
                pass
    return controller
"""


@pytest.mark.slow
@pytest.mark.parametrize("command", ["run", "sweep"])
@pytest.mark.parametrize("how", ["SIGINT", "SIGTERM"])
def test_an_interrupt_ends_a_run_or_sweep_with_a_stuck_controller_within_10_s(tmp_path, command, how):
    (tmp_path / "stuck.py").write_text(STUCK)
    spec = f"{tmp_path / 'stuck.py'}:" + ("make" if command == "run" else "swallow")
    argv = [*CLI, command, str(BASE), "--set", "sim.duration=0.3", "--no-recording", "--controller", spec, "--out",
            str(tmp_path / "o")]
    if command == "sweep":
        argv += ["--grid", "plant.payload=0,0.6,1.2", "--parallel", "2", "--quiet"]
    proc = subprocess.Popen(argv, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    time.sleep(12)  # imported, compiled the user's kernel, stuck
    assert proc.poll() is None, proc.communicate()
    family = _descendants(proc.pid) + [proc.pid]
    t0 = time.monotonic()
    os.killpg(proc.pid, getattr(signal, how))  # a terminal's Ctrl-C reaches the whole group
    _, err = proc.communicate(timeout=30)
    assert time.monotonic() - t0 < 10, err
    assert proc.returncode == (130 if how == "SIGINT" else 143), err
    assert "Traceback" not in err and "Exception ignored" not in err, err
    _wait_for(lambda: not _alive(family), 5)
    assert not _alive(family)


@pytest.mark.slow
def test_three_ctrl_c_during_a_sweep_print_one_line(tmp_path):
    # 40 runs of ~1 s each on a quiet machine (~20 s in all): the interrupts at 8 s land mid-sweep whether the
    # kernels are cached or still compiling (4 runs finished before 8 s on a quiet machine with a warm cache).
    proc = subprocess.Popen([*CLI, "sweep", str(BASE), "--grid", "sim.duration=20:23.9:40", "--batch", "1",
                             "--parallel", "2", "--no-recording", "--quiet", "--out", str(tmp_path), "--name", "sw"],
                            env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    time.sleep(8)
    for _ in range(3):
        os.killpg(proc.pid, signal.SIGINT)
        time.sleep(0.03)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130 and "Exception ignored" not in err and "Traceback" not in err, err
    assert err.strip().count("\n") == 0, err


@pytest.mark.parametrize("argv", [
    ["advise", "--duration", "50000"],
    ["compare-ch2", "--set", "sim.duration=50000"],
    ["run", "--duration", "50000"],
    ["sweep", "--grid", "sim.duration=50000,1", "--parallel", "1"],
    ["ch2", "--duration", "50000"],
    ["ch3", "--duration", "50000"],
    ["ch2", "--duration", "1e308"],
])
def test_every_command_checks_memory_before_it_allocates(tmp_path, capsys, argv):
    t0 = time.monotonic()
    assert main([*argv, "--out", str(tmp_path / "o")]) == 2
    one_line_error(capsys, "sim.duration")
    assert time.monotonic() - t0 < 30 and not (tmp_path / "o").exists()


@pytest.mark.parametrize("argv, field", [
    (["--set", "estimator.eps=5e-324"], "estimator.eps"),
    (["--set", "estimator.alpha1=1e200"], "estimator.alpha1"),
    (["--set", "estimator.alpha2=1e300"], "estimator.alpha2"),
    (["--duration", "1e308"], "sim.duration"),
    (["--set", "sim.duration=1e308"], "sim.duration"),
])
@pytest.mark.parametrize("command", ["run", "sweep"])
def test_extreme_values_are_refused_before_any_arithmetic_overflows(tmp_path, capsys, argv, field, command):
    extra = ["--grid", "plant.payload=0,1", "--parallel", "1"] if command == "sweep" else []
    assert main([command, *argv, *extra, "--out", str(tmp_path / "o")]) == 2
    one_line_error(capsys, field)


def test_extreme_values_through_a_grid_and_the_environment_are_refused(tmp_path, capsys):
    from vsc_robot.env import TrackingEnv

    assert main(["sweep", "--grid", "sim.duration=1e308,1", "--out", str(tmp_path)]) == 2
    one_line_error(capsys, "sim.duration")
    with pytest.raises(ScenarioError, match="sim.duration"):
        TrackingEnv("oh1994_two_link", overrides={"sim.duration": 1e308})


def test_an_e0_with_a_million_entries_is_blamed_on_initial_e0(tmp_path, capsys):
    f = scenario_file(tmp_path, 'name = "e0"\n[initial]\ne0 = [' + ",".join(["0.0"] * 1_000_000) + "]\n")
    assert main(["run", str(f), "--out", str(tmp_path / "o")]) == 2
    one_line_error(capsys, "initial.e0")


@pytest.mark.parametrize("text, needle", [
    ("name = 'd'\n[" + ".".join(["a"] * 3000) + "]\nx = 1\n", "nested too deeply"),
    ("name = 'd'\nx = " + "{a = " * 5000 + "1" + "}" * 5000 + "\n", "nested too deeply"),
    ("name = 'd'\nx = " + "[" * 5000 + "]" * 5000 + "\n", "nested too deeply"),
])
def test_deep_toml_nesting_is_one_line(tmp_path, capsys, text, needle):
    assert main(["run", str(scenario_file(tmp_path, text)), "--out", str(tmp_path / "o")]) == 2
    one_line_error(capsys, needle)


def test_a_value_where_a_table_belongs_and_an_override_below_it_is_one_line(tmp_path, capsys):
    f = scenario_file(tmp_path, "name = 'p'\nplant = 5\n")
    assert main(["run", str(f), "--set", "plant.payload=1", "--out", str(tmp_path / "o")]) == 2
    one_line_error(capsys, "plant")
    assert main(["run", "--set", "plant.payload=" + "[" * 3000 + "]" * 3000, "--out", str(tmp_path / "o")]) == 2
    one_line_error(capsys, "nested too deeply")


BAD_PROTOCOL = """
import sys
import numpy as np

class Base:
    def __init__(self, scenario):  # NAME(scenario) makes the controller
        pass

    def __call__(self, t, q_meas):
        return np.zeros(len(q_meas))

class SignalsText(Base):
    signal_names = ("s",)
    signals = "abc"

class SignalsMissing(Base):
    signal_names = ("s",)

class NamesText(Base):
    signal_names = "abc"

class InfoFive(Base):
    signal_info = 5

class Raising:
    def __array__(self, *args, **kwargs):
        raise RuntimeError("no array today")

class ArrayRaises(Base):
    def __call__(self, t, q_meas):
        return Raising()

class Exits(Base):
    def __call__(self, t, q_meas):
        sys.exit(0)

def exits_in_factory(scenario):
    sys.exit(0)
"""


@pytest.mark.parametrize("name, needle", [
    ("SignalsText", "controller.signals"), ("SignalsMissing", "controller.signals"),
    ("NamesText", "controller.signal_names"), ("InfoFive", "controller.signal_info"),
    ("ArrayRaises", "RuntimeError"), ("Exits", "sys.exit(0)"), ("exits_in_factory", "sys.exit(0)")])
def test_a_controller_that_breaks_the_protocol_or_exits_is_one_line_exit_2(tmp_path, capsys, name, needle):
    (tmp_path / "bad.py").write_text(BAD_PROTOCOL)
    spec = f"{tmp_path / 'bad.py'}:{name}"
    assert main(["run", *FAST, "--controller", spec, "--out", str(tmp_path / "o")]) == 2
    one_line_error(capsys, needle)
    assert not (tmp_path / "o").exists() or list((tmp_path / "o").iterdir()) == []
    if name == "Exits":  # a sweep records it as a failed run and exits 1, never 0
        assert main(["sweep", "--grid", "plant.payload=0,1", *FAST, "--controller", spec, "--parallel", "1",
                     "--quiet", "--out", str(tmp_path / "o")]) == 1
        assert "sys.exit(0)" in capsys.readouterr().out


def test_a_bad_dask_scheduler_address_is_one_line_at_once(tmp_path, capsys):
    pytest.importorskip("distributed")
    t0 = time.monotonic()
    assert main([*_sweep_argv(tmp_path), "--executor", "dask", "--scheduler", "tcp://127.0.0.1:notaport"]) == 2
    one_line_error(capsys, "--scheduler")
    assert time.monotonic() - t0 < 10 and not (tmp_path / "sweeps").exists()


def test_a_benchmark_with_failed_rows_exits_1(tmp_path, monkeypatch, capsys):
    from vsc_robot import benchmark

    def one_failed(*args, **kwargs):
        d = tmp_path / "b"
        d.mkdir(exist_ok=True)
        (d / "benchmark.md").write_text("table\n")
        return {"name": "b", "directory": str(d), "runs": 2, "executed": 2, "reused": 0, "failed": 1,
                "wall_time_s": 1.0, "run_steps": 10, "us_per_run_step": 1.0, "bare_mj_step_us": 1.0,
                "ratio_to_bare": 1.0, "phases_s": {}, "seeds": 1, "recording": "none"}

    monkeypatch.setattr(benchmark, "benchmark", one_failed)
    assert main(["benchmark", "--out", str(tmp_path)]) == 1


def test_an_old_run_that_cannot_be_removed_is_said_truly_the_new_one_is_published(tmp_path, monkeypatch, capsys):
    out = tmp_path / "out"
    assert main(["run", *FAST, "--out", str(out)]) == 0
    run_dir = out / rname({"sim.duration": 0.05})
    first = (run_dir / "metrics.json").read_text()
    real = outputs._remove_owned

    def immutable(path, root):  # as `chattr +i trajectory.npz` makes the old run's removal fail
        if ".tmp-" in path.name or ".old-" in path.name:
            raise PermissionError(errno.EPERM, "Operation not permitted", str(path / "trajectory.npz"))
        real(path, root)

    monkeypatch.setattr(outputs, "_remove_owned", immutable)
    capsys.readouterr()
    assert main(["run", *FAST, "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "new result is in place" in err and "nothing was replaced" not in err, err
    assert outputs.verify_manifest(run_dir) is None and (run_dir / "metrics.json").read_text() == first


def test_keep_metrics_is_not_refused_for_a_trajectory_it_does_not_keep(tmp_path, monkeypatch, capsys):
    from collections import namedtuple

    real = shutil.disk_usage
    usage = namedtuple("usage", "total used free")

    def small_disk(path):
        u = real(path)
        return usage(u.total, u.total - 200 * 1024, 200 * 1024)  # 200 KiB free: a trajectory needs ~800

    monkeypatch.setattr(shutil, "disk_usage", small_disk)
    argv = ["sweep", str(BASE), "--grid", "plant.payload=0,1.2", "--keep", "metrics", "--set", "sim.duration=0.5",
            "--parallel", "1", "--quiet", "--out", str(tmp_path), "--name", "m"]
    assert main(argv) == 0, capsys.readouterr()
    assert main(["run", "--duration", "0.5", "--out", str(tmp_path), "--no-recording"]) == 2  # one that keeps it
    one_line_error(capsys, "trajectory")


def test_rerun_native_log_lines_are_held_back_before_a_recording_error(tmp_path, capfd):
    with pytest.raises(OutputError, match="recording.rrd: the Rerun recording could not be written"):
        with outputs.recording_errors(tmp_path / "recording.rrd"):
            os.write(2, b"[2026-12-21T10:00:00Z ERROR re_log] No space left on device (os error 28)\n")
            raise RuntimeError("File-writer thread shut down prematurely")
    assert "re_log" not in capfd.readouterr().err
    with outputs.recording_errors(tmp_path / "recording.rrd"):  # a success passes the lines on
        os.write(2, b"[native] a warning worth reading\n")
    assert "a warning worth reading" in capfd.readouterr().err


def test_a_full_disk_while_writing_a_sweep_or_benchmark_recording_is_one_line(tmp_path, monkeypatch):
    import rerun as rr

    from vsc_robot import recording

    def dead(self, *args, **kwargs):
        raise RuntimeError("File-writer thread shut down prematurely")

    monkeypatch.setattr(rr.RecordingStream, "flush", dead)
    traj = sweep_traj()
    with pytest.raises(OutputError, match="benchmark.rrd: the Rerun recording could not be written"):
        recording.write_sweep_recording(tmp_path / f".benchmark.rrd.tmp-{outputs._HOST}-1-0123abcd.rrd",
                                        [("a", traj, {})], name="b")


def sweep_traj() -> Trajectory:
    from vsc_robot.run import simulate_scenario

    return simulate_scenario(scenario.load(BASE, {"sim.duration": 0.05}))


def test_a_truncated_kernel_cache_is_discarded_and_rebuilt_with_one_line(tmp_path, capfd):
    import vsc_robot  # noqa: F401 - installs the guard
    from numba.core import caching

    f = caching.IndexDataCacheFile(str(tmp_path), "kernel-f", "stamp")
    f.save("key", ("some", "compiled", "data" * 1000))
    nbc = next(tmp_path.glob("*.nbc"))
    nbc.write_bytes(nbc.read_bytes()[:50])  # truncated, as a full disk or a kill leaves it
    assert f.load("key") is None  # a cache miss: numba compiles the kernel again and saves it
    err = capfd.readouterr().err
    assert err.count("\n") == 1 and "damaged" in err and str(nbc) in err, err
    assert not nbc.exists()
    (tmp_path / "kernel-f.nbi").write_bytes(b"\x80\x04garbage")  # a damaged index too
    assert f.load("key") is None


def test_a_full_kernel_cache_names_the_directory_and_the_run_goes_on(tmp_path, monkeypatch, capfd):
    import numba
    from numba.core import caching

    import vsc_robot  # noqa: F401

    def full(self, name, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(caching.IndexDataCacheFile, "_save_data", full)
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "cache"))
    from numba.core import config

    config.reload_config()
    try:
        @numba.njit(cache=True)
        def twice(x):
            return 2 * x

        assert twice(21) == 42
    finally:
        monkeypatch.undo()
        config.reload_config()
    err = capfd.readouterr().err
    assert "cannot save compiled kernels to" in err and str(tmp_path / "cache") in err, err


def test_chattr_immutable_trajectory_rerun_tells_the_truth(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", *FAST, "--out", str(out)]) == 0
    npz = out / rname({"sim.duration": 0.05}) / "trajectory.npz"
    if subprocess.run(["chattr", "+i", str(npz)], capture_output=True).returncode != 0:
        pytest.skip("chattr +i is not permitted here")
    try:
        capsys.readouterr()
        assert main(["run", *FAST, "--out", str(out)]) == 0  # published: the new run is in place
        err = capsys.readouterr().err
        assert "new result is in place" in err and "could not be removed" in err, err
        assert outputs.verify_manifest(npz.parent) is None
    finally:
        for p in out.rglob("trajectory.npz"):
            subprocess.run(["chattr", "-i", str(p)], capture_output=True)


@pytest.fixture
def tiny_disk(tmp_path):
    """A 1400 KiB tmpfs: a real full disk (skipped where mounting is not permitted). A 0.4 s run's trajectory
    (1.0 MB) fits, its recording (0.8 MB) does not: Rerun's file writer fails."""
    mnt = tmp_path / "tiny"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1400k", "tmpfs", str(mnt)],
                      capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def test_a_really_full_disk_is_one_line_without_rerun_log_lines(tiny_disk):
    proc = subprocess.run([*CLI, "run", "--duration", "0.4", "--out", str(tiny_disk / "o")], env=ENV,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr
    err = proc.stderr.strip()
    assert err.count("\n") == 0 and err.startswith("vsc-robot: error:") and "is the disk full" in err, err
    assert "re_log" not in err and "ERROR" not in err and ".tmp-" not in err, err  # Rerun's own 3 lines held back
    run_dir = tiny_disk / "o" / rname({"sim.duration": 0.4})
    assert not run_dir.exists() and hidden(tiny_disk / "o") == []
