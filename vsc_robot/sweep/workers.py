"""How a sweep's runs execute: one run or a lockstep batch per task, on a local process pool or Dask, and
the worker processes' lifetime (they end with the sweep, however it ends)."""

from __future__ import annotations

import contextlib
import math
import os
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from vsc_robot.errors import OutputError, ScenarioError
from vsc_robot.scenario import Scenario
from vsc_robot.sweep.spec import BATCH_LOG_BYTES, PlannedRun


@dataclass(frozen=True)
class Outcome:
    """A run as the sweep saw it (picklable, plain fields).

    Attributes:
        name: Run name.
        status: ``"ok"`` or ``"failed"``.
        reason: Failure reason (empty when ok).
        metrics: metrics.json content (empty when failed).
        skipped: True if a valid earlier result was reused.
        wall_time_s: Seconds the run's simulation took (0 if skipped or failed early).
        total_time_s: Seconds the whole run took in its worker, build and writes included.
        n_steps: Control steps simulated (0 if skipped or failed).
        fatal: The run could not be written (disk full, directory gone or read-only): the sweep stops.
    """

    name: str
    status: str
    reason: str = ""
    metrics: dict = field(default_factory=dict)
    skipped: bool = False
    wall_time_s: float = 0.0
    total_time_s: float = 0.0
    n_steps: int = 0
    fatal: bool = False


def execute_one(s: Scenario, runs_dir: str, name: str, keep: str, controller: str | None = None,
                wall_timeout: float | None = None) -> Outcome:
    """Runs one scenario in a worker; any error becomes a failed outcome with its reason.

    ``controller``: a user's controller spec (``FILE.py:NAME``), made for ``s`` in the worker and run
    instead of the scenario's composition, in a child process of the worker
    (:func:`vsc_robot.isolation.run_isolated`: a controller stuck in compiled code can still be stopped).
    ``wall_timeout``: the run's wall-clock budget, s (None: none); past it the run fails with that reason.
    Top-level (picklable) so process pools and Dask workers can call it.
    """
    from vsc_robot import testbed
    from vsc_robot.run import run

    t0 = time.perf_counter()
    try:
        if controller:
            ctrl = testbed.load_controller(controller, s)
            res = testbed.write_controller_run(s, ctrl, runs_dir, name=name, record=keep == "recordings",
                                               keep_trajectory=keep != "metrics",
                                               provenance=testbed.controller_provenance(controller, ctrl),
                                               isolate=True, wall_timeout=wall_timeout)
        else:
            res = run(s, runs_dir, name=name, record=keep == "recordings", keep_trajectory=keep != "metrics",
                      wall_timeout=wall_timeout)
    except OutputError as exc:  # the output directory is unusable: every later run would fail the same way
        return Outcome(name, "failed", str(exc), total_time_s=time.perf_counter() - t0, fatal=True)
    except Exception as exc:  # a sweep records every failure and carries on with the other runs
        return Outcome(name, "failed", f"{type(exc).__name__}: {exc}", total_time_s=time.perf_counter() - t0)
    return Outcome(res.name, res.status, res.reason, res.metrics, False, res.wall_time_s,
                   time.perf_counter() - t0, res.n_steps)


def execute_batch(scenarios: list[Scenario], runs_dir: str, names: list[str], keep: str,
                  controllers: list[str | None] | None = None, wall_timeout: float | None = None) -> list[Outcome]:
    """Runs scenarios in lockstep in a worker (:func:`vsc_robot.run.run_batch`); errors become failed outcomes.

    ``controllers``: per run, a user's controller spec or None (:class:`PlannedRun`); a user's controller
    runs alone, in Python. ``wall_timeout``: each run's wall-clock budget, s (a lockstep batch of R runs gets
    R times it; past it, each of its runs is run alone with its own). Top-level (picklable) so process pools
    and Dask workers can call it.
    """
    if controllers and any(controllers):
        return [execute_one(s, runs_dir, n, keep, c, wall_timeout) for s, n, c in zip(scenarios, names, controllers)]
    if len(scenarios) == 1:
        return [execute_one(scenarios[0], runs_dir, names[0], keep, None, wall_timeout)]
    from vsc_robot.run import run_batch

    t0 = time.perf_counter()
    try:
        results = run_batch(scenarios, runs_dir, names, record=keep == "recordings", keep_trajectory=keep != "metrics",
                            wall_timeout=wall_timeout)
    except OutputError as exc:
        return [Outcome(n, "failed", str(exc), fatal=True) for n in names]
    except Exception:  # noqa: BLE001 - e.g. a write failed: each run alone, so each failure has its own reason
        return [execute_one(s, runs_dir, n, keep, None, wall_timeout) for s, n in zip(scenarios, names)]
    total = (time.perf_counter() - t0) / len(scenarios)
    return [Outcome(r.name, r.status, r.reason, r.metrics, False, r.wall_time_s, total, r.n_steps) for r in results]


def plan_batches(tasks: list[PlannedRun], workers: int, max_batch: int) -> list[list[PlannedRun]]:
    """Groups runs into lockstep batches: runs with one batch key, split evenly so that every worker
    gets work, at most ``max_batch`` runs (and :data:`BATCH_LOG_BYTES` of logs) per batch."""
    from vsc_robot.build import batch_key
    from vsc_robot.simulate import n_control_steps

    groups: dict[tuple, list[PlannedRun]] = {}
    for t in tasks:
        try:
            key = ("alone", t.name) if t.controller else batch_key(t.scenario)  # a user's controller: in Python
        except Exception:  # noqa: BLE001 - e.g. a missing model file: let the run itself report it
            key = ("alone", t.name)
        groups.setdefault(key, []).append(t)
    batches = []
    for group in groups.values():
        s = group[0].scenario
        n_joints = max(1, len(s.initial.e0) // 2)
        log_bytes = n_control_steps(s.sim.duration, s.control_dt) * 13 * n_joints * 8
        cap = max(1, min(max_batch, BATCH_LOG_BYTES // max(1, log_bytes)))
        n_batches = max(math.ceil(len(group) / cap), min(workers, len(group)))
        size = math.ceil(len(group) / n_batches)
        batches += [group[i:i + size] for i in range(0, len(group), size)]
    return batches


_WARM_ENV = "VSC_ROBOT_SWEEP_WARM_PRELOAD"


def warm_up() -> None:
    """Imports the run modules and runs a 10-step default scenario, so that lazy work done once
    per process (numba cache loading, MJCF schema parsing) is out of the way.

    Best effort: a failure here is left for the real runs to report.
    """
    import tempfile

    from vsc_robot import scenario
    from vsc_robot.run import run, run_batch

    try:
        s = scenario.load(scenario.DEFAULT_SCENARIO, {"sim.duration": 1e-3, "sim.window": [0.0, 1e-3]})
        with tempfile.TemporaryDirectory() as tmp:
            run(s, tmp, record=False)
            run_batch([s, s], tmp, ["a", "b"], record=False)
    except Exception:  # noqa: BLE001 - warm-up only
        pass


class _WorkerTerminated(SystemExit):
    """SIGTERM in a pool worker busy with a task: unwinds it (its temporary directory is removed), then the
    worker exits (:func:`_pool_task`)."""


_in_task = False


def _on_worker_sigterm(signum, frame) -> None:
    if not _in_task:
        # Idle: nothing to clean up. Exit at once, as SIGTERM's default would: the pool also terminates its
        # workers this way when one dies, and then waits for them.
        os._exit(128 + signum)
    raise _WorkerTerminated(128 + signum)


def _process_identity(pid: int) -> str | None:
    """The pid's start time (from /proc), which tells a live process from a later one with the same pid."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[19]
    except (OSError, IndexError):
        return None


def _watch_sweep(sweep_pid: int, identity: str | None) -> None:
    # A forkserver's workers are the forkserver's children, and the forkserver lives as long as they do: they
    # must notice the sweep's death themselves. Checked once a second; SIGTERM then cleans up (see above).
    while True:
        time.sleep(1.0)
        try:
            os.kill(sweep_pid, 0)
            gone = identity is not None and _process_identity(sweep_pid) != identity
        except ProcessLookupError:
            gone = True
        except OSError:
            gone = False
        if gone:
            os.kill(os.getpid(), signal.SIGTERM)
            return


def _die_with_sweep(sweep_pid: int) -> None:
    """Makes this worker end (SIGTERM) when the sweep's process dies, however it dies (SIGKILL included)."""
    import threading

    if sys.platform.startswith("linux") and os.getppid() == sweep_pid:
        import ctypes

        with contextlib.suppress(OSError, AttributeError):  # forked worker: the kernel tells it at once
            ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM), 0, 0, 0)  # PR_SET_PDEATHSIG
    threading.Thread(target=_watch_sweep, args=(sweep_pid, _process_identity(sweep_pid)), daemon=True,
                     name="vsc-robot-watch-sweep").start()


def _warm_worker(sweep_pid: int | None = None) -> None:
    # The sweep's process handles Ctrl-C (the terminal sends SIGINT to the whole group) and stops the workers
    # with SIGTERM; a worker whose sweep dies gets SIGTERM too.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _on_worker_sigterm)
    if sweep_pid is not None:
        _die_with_sweep(sweep_pid)
    # Spawned workers (no forkserver) import the heavy modules before their first task.
    import vsc_robot.run  # noqa: F401


def _pool_task(scenarios: list[Scenario], runs_dir: str, names: list[str], keep: str,
               controllers: list[str | None] | None = None, wall_timeout: float | None = None) -> list[Outcome]:
    """:func:`execute_batch` in a pool worker: a SIGTERM ends the worker once its temporaries are removed."""
    global _in_task
    _in_task = True
    try:
        return execute_batch(scenarios, runs_dir, names, keep, controllers, wall_timeout)
    except _WorkerTerminated as exc:
        os._exit(int(exc.code or 143))  # no queue or thread clean-up: the pool is being torn down
    finally:
        _in_task = False


def _local_map(batches: list[list[PlannedRun]], runs_dir: Path, keep: str, workers: int,
               on_done: Callable[[Outcome], None], wall_timeout: float | None = None) -> None:
    if workers == 1:
        for b in batches:  # in-process: no pool start-up for one worker
            for o in execute_batch([t.scenario for t in b], str(runs_dir), [t.name for t in b], keep,
                                   [t.controller for t in b], wall_timeout):
                on_done(o)
        return
    import multiprocessing as mp

    method = _start_method()
    ctx = mp.get_context(method)
    if method == "forkserver":
        # The forkserver imports this module; with _WARM_ENV set it also runs warm_up() there once,
        # so every worker forked from it starts warm (a no-op if the server already runs).
        ctx.set_forkserver_preload(["vsc_robot.sweep"])
        os.environ[_WARM_ENV] = "1"
    try:
        lost = _pool_map(ctx, batches, runs_dir, keep, workers, on_done, wall_timeout)
    finally:
        os.environ.pop(_WARM_ENV, None)
    if lost:
        # A dead worker breaks the whole pool: every unfinished run is lost with it. Retry those one
        # at a time, each in a fresh pool, so a run that crashes its worker fails alone.
        print(f"sweep: a worker process died; retrying {len(lost)} run(s) one at a time", file=sys.stderr)
        for t in lost:
            if _pool_map(ctx, [[t]], runs_dir, keep, 1, on_done, wall_timeout):
                on_done(Outcome(t.name, "failed", "worker process died while running it (twice)"))


def _start_method() -> str:
    """How the local pool starts its workers: ``fork`` when that is safe, else ``forkserver`` (or ``spawn``).

    Forked workers start at once with everything this process has imported and loaded (numba's
    compiled kernels included), which is most of a short sweep's start-up. Forking is unsafe in a
    process with other threads that may hold locks: any other Python thread, or rerun's (its
    recording streams run native threads), so with either the pool uses a clean forkserver.
    (OpenBLAS's idle threads are safe: it re-initializes them after a fork.)
    """
    import multiprocessing as mp
    import threading

    methods = mp.get_all_start_methods()
    if "fork" in methods and threading.active_count() == 1 and not any(
            m == "rerun" or m.startswith(("rerun.", "rerun_bindings")) for m in sys.modules):
        return "fork"
    return "forkserver" if "forkserver" in methods else "spawn"


def _pool_map(ctx: Any, batches: list[list[PlannedRun]], runs_dir: Path, keep: str, workers: int,
              on_done: Callable[[Outcome], None], wall_timeout: float | None = None) -> list[PlannedRun]:
    """Runs the batches on a process pool; returns the runs lost to a dead worker (not reported)."""
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_warm_worker,
                               initargs=(os.getpid(),))
    lost: list[PlannedRun] = []
    try:
        futures = {pool.submit(_pool_task, [t.scenario for t in b], str(runs_dir), [t.name for t in b], keep,
                               [t.controller for t in b], wall_timeout): b
                   for b in batches}
        for fut in as_completed(futures):
            try:
                outcomes = fut.result()
            except BrokenProcessPool:
                lost += futures[fut]
                continue
            for o in outcomes:
                on_done(o)
    except BaseException:
        from vsc_robot.isolation import _interrupts_held

        with _interrupts_held():  # a second Ctrl-C must not cut the workers' stop short
            _stop_pool(pool)
        raise
    pool.shutdown(wait=True)
    order = {t.name: i for i, t in enumerate(t for b in batches for t in b)}
    return sorted(lost, key=lambda t: order[t.name])


#: Seconds pool workers get to end after SIGTERM (a worker stops its run's child process, 2 s at most, and
#: removes its temporary) before they are killed (SIGKILL).
STOP_WORKERS_S = 5.0


def _stop_pool(pool: Any, grace: float = STOP_WORKERS_S) -> None:
    """Cancels what has not started and stops the workers now: SIGTERM (each removes its temporary first),
    then SIGKILL for any still alive after ``grace`` seconds (one stuck in compiled code)."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        with contextlib.suppress(Exception):
            proc.terminate()
    deadline = time.monotonic() + grace
    for proc in procs:
        with contextlib.suppress(Exception):
            proc.join(timeout=max(0.0, deadline - time.monotonic()))
    for proc in procs:
        with contextlib.suppress(Exception):
            if proc.is_alive():
                proc.kill()
                proc.join(timeout=2.0)


#: Seconds to wait for a Dask scheduler to answer.
DASK_CONNECT_S = 10.0


def check_scheduler(address: str) -> str:
    """A Dask scheduler address, ``PROTOCOL://HOST:PORT`` (or ``HOST:PORT``), with a port in 1..65535; one line
    naming ``--scheduler`` otherwise."""
    import re

    m = re.fullmatch(r"(?:(tcp|tls|ws|wss|ucx|inproc)://)?(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.\-]+):(\d{1,5})", address or "")
    if m is None or not 1 <= int(m[3]) <= 65535:
        raise ScenarioError(f"--scheduler: expected a Dask scheduler address PROTOCOL://HOST:PORT with a port in "
                            f"1..65535, e.g. tcp://127.0.0.1:8786 (got {address!r})")
    return address


def _dask_client(client_cls, scheduler: str):
    """A client of ``scheduler``, or a one-line error naming ``--scheduler`` when none answers in time."""
    check_scheduler(scheduler)
    try:
        return client_cls(scheduler, set_as_default=False, timeout=DASK_CONNECT_S)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ScenarioError(f"--scheduler {scheduler}: no Dask scheduler answered within {DASK_CONNECT_S:g} s "
                            f"({type(exc).__name__}); start one (dask scheduler) or check the address") from None


def _local_cluster(n_workers: int | None = None):
    """A Dask cluster on this machine (``--executor dask`` without ``--scheduler``): one single-threaded worker
    process per core, no dashboard. What a real cluster gives (hosts, a shared directory) is in
    ``docs/distributed.md``."""
    from distributed import LocalCluster

    return LocalCluster(n_workers=n_workers or os.cpu_count() or 1, threads_per_worker=1, processes=True,
                        host="127.0.0.1", dashboard_address=None)  # loopback only: nothing listens outside


def _dask_map(tasks: list[PlannedRun], runs_dir: Path, keep: str, scheduler: str | None, max_batch: int,
              on_done: Callable[[Outcome], None], wall_timeout: float | None = None) -> None:
    """Runs the tasks on the Dask scheduler at ``scheduler``, or on a local cluster started here when None."""
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise ScenarioError("--executor dask: needs dask.distributed (pip install 'vsc-robot[dask]')") from None
    # Workers write into runs_dir themselves: it must be on a file system they all share.
    with contextlib.ExitStack() as stack:
        if scheduler is None:
            client = stack.enter_context(Client(stack.enter_context(_local_cluster()), set_as_default=False))
        else:
            client = stack.enter_context(_dask_client(Client, scheduler))
        # As many batches as the cluster has worker threads (at most max_batch runs each).
        slots = sum(w.get("nthreads", 1) for w in client.scheduler_info().get("workers", {}).values())
        batches = plan_batches(tasks, max(1, slots), max_batch)
        futures = {client.submit(execute_batch, [t.scenario for t in b], str(runs_dir.resolve()), [t.name for t in b],
                                 keep, [t.controller for t in b], wall_timeout, key=f"vsc-batch-{runs_dir.parent.name}-{b[0].name}-{time.time_ns()}",
                                 pure=False): b
                   for b in batches}
        try:
            for fut in as_completed(list(futures), loop=client.loop):
                try:
                    outcomes = fut.result()
                except Exception as exc:  # a lost worker or cancelled task: record, continue
                    outcomes = [Outcome(t.name, "failed", f"dask: {type(exc).__name__}: {exc}") for t in futures[fut]]
                for o in outcomes:
                    on_done(o)
        except BaseException:
            client.cancel(list(futures))
            raise
