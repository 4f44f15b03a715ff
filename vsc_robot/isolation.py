"""A job in a forked child process that can always be stopped: Ctrl-C, SIGTERM or a wall-clock budget.

A controller compiled with numba that loops forever never returns to the interpreter, so neither SIGINT nor a
timer can stop it in the process that runs it. :func:`run_isolated` runs the closed loop in a forked child and
only waits in this process; on an interrupt or at the budget it stops the child (SIGTERM, then SIGKILL).
This module imports only the standard library and :mod:`vsc_robot.errors`, so every module may use it
(``run``, ``testbed``, the sweep's workers) without an import circle.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import select
import signal
import sys
import time

from vsc_robot.errors import ControllerError, WallTimeout


#: Seconds a run's process gets to stop after SIGTERM (it removes its temporary) before SIGKILL.
STOP_GRACE_S = 2.0


@contextlib.contextmanager
def _interrupts_held():
    """SIGINT and SIGTERM ignored for the few seconds a stuck child is being stopped (in the main thread)."""
    import threading

    old = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(ValueError, OSError):
                old[sig] = signal.signal(sig, signal.SIG_IGN)
    try:
        yield
    finally:
        for sig, prev in old.items():
            with contextlib.suppress(ValueError, OSError, TypeError):
                signal.signal(sig, prev if prev is not None else signal.SIG_DFL)


def _stop_child(pid: int, grace: float = STOP_GRACE_S) -> None:
    """SIGTERM, then SIGKILL after ``grace`` seconds if it has not ended; reaps it."""
    with _interrupts_held():
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGTERM)
        deadline = time.monotonic() + grace
        while time.monotonic() < deadline:
            try:
                if os.waitpid(pid, os.WNOHANG)[0] == pid:
                    return
            except ChildProcessError:
                return
            time.sleep(0.02)
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
        with contextlib.suppress(ChildProcessError):
            os.waitpid(pid, 0)


def _mapping_proxy(d: dict):
    import types

    return types.MappingProxyType(d)


def _dumps(obj) -> bytes:
    """pickle.dumps that also carries read-only mappings (a Trajectory's signals and info are ones)."""
    import copyreg
    import io
    import types

    buf = io.BytesIO()
    pickler = pickle.Pickler(buf, protocol=pickle.HIGHEST_PROTOCOL)
    pickler.dispatch_table = {**copyreg.dispatch_table,
                              types.MappingProxyType: lambda m: (_mapping_proxy, (dict(m),))}
    pickler.dump(obj)
    return buf.getvalue()


def _child_main(fn, w: int, parent: int) -> None:
    """In the forked child: run ``fn``, send back ("ok", result) or ("err", exception), and end at once."""
    code = 0
    try:
        if sys.platform.startswith("linux"):
            import ctypes

            with contextlib.suppress(Exception):  # die with the parent, however it dies (PR_SET_PDEATHSIG)
                ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL), 0, 0, 0)
            if os.getppid() != parent:
                os._exit(1)
        try:
            msg = ("ok", fn())
        except SystemExit as exc:  # sys.exit() somewhere in the user's code, outside the loop's own check
            msg = ("err", ControllerError(f"the controller called sys.exit({exc.code!r})"))
        except BaseException as exc:  # noqa: BLE001 - every outcome goes back to the parent
            msg = ("err", exc)
        try:
            data = _dumps(msg)
        except Exception:  # noqa: BLE001 - an exception that does not pickle: its text
            data = _dumps(("err", ControllerError(f"{type(msg[1]).__name__}: {msg[1]}")))
        view = memoryview(data)
        while view:
            view = view[os.write(w, view):]
    except BaseException:  # noqa: BLE001 - the parent reports a child that sent nothing
        code = 1
    finally:
        with contextlib.suppress(Exception):
            sys.stdout.flush()
            sys.stderr.flush()
        os._exit(code)


def run_isolated(fn, *, wall_timeout: float | None = None, what: str = "run", on_abort=None):
    """``fn()`` in a forked child process: returns its result or raises its exception, and can always be stopped.

    Why a process: a controller compiled with numba (``@njit``) that loops forever never returns to the
    interpreter, so neither SIGINT nor a timer can stop it in this process; nor can a Python controller
    that swallows every exception (KeyboardInterrupt included). Here this process only waits: on SIGINT or
    SIGTERM, or when ``wall_timeout`` seconds have passed, it sends the child SIGTERM (it removes its
    temporary and ends) and SIGKILL :data:`STOP_GRACE_S` seconds later, then raises (KeyboardInterrupt /
    :class:`~vsc_robot.errors.Terminated`, or :class:`~vsc_robot.errors.WallTimeout`). The child dies with
    this process (``PR_SET_PDEATHSIG``). Where ``os.fork`` is missing, ``fn`` runs here (no budget).

    Args:
        fn: What to run (the closed loop: its result, a trajectory, must pickle; the caller writes the files).
        wall_timeout: Seconds of wall-clock time ``fn`` may take (None: no limit).
        what: How the timeout's message names the job.
        on_abort: Called after the child was stopped (e.g. to remove its temporary at once).
    """
    if not hasattr(os, "fork"):
        return fn()
    r, w = os.pipe()
    parent = os.getpid()
    with contextlib.suppress(Exception):
        sys.stdout.flush()
        sys.stderr.flush()
    pid = os.fork()
    if pid == 0:
        os.close(r)
        _child_main(fn, w, parent)
    os.close(w)
    chunks: list[bytes] = []
    deadline = None if not wall_timeout else time.monotonic() + wall_timeout
    try:
        while True:
            wait = None if deadline is None else max(0.0, deadline - time.monotonic())
            ready, _, _ = select.select([r], [], [], wait)
            if not ready:
                _stop_child(pid)
                if on_abort is not None:
                    on_abort()
                raise WallTimeout(f"{what}: still running after its wall-clock budget of {wall_timeout:g} s "
                                  "(--wall-timeout); stopped, nothing of it was written")
            chunk = os.read(r, 1 << 20)
            if not chunk:
                break
            chunks.append(chunk)
    except BaseException as exc:
        if not isinstance(exc, WallTimeout):
            _stop_child(pid)
            if on_abort is not None:
                with contextlib.suppress(Exception):
                    on_abort()
        raise
    finally:
        os.close(r)
    try:
        _, status = os.waitpid(pid, 0)
    except ChildProcessError:
        status = 0
    if not chunks:
        how = (f"killed by signal {os.WTERMSIG(status)}" if os.WIFSIGNALED(status) else
               f"exit status {os.WEXITSTATUS(status)}")
        if on_abort is not None:
            on_abort()
        raise ControllerError(f"{what}: its process ended without a result ({how}; out of memory, or the "
                              "controller's native code crashed)")
    kind, value = pickle.loads(b"".join(chunks))
    if kind == "err":
        raise value
    return value
