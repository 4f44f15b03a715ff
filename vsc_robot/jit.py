"""The loop's kernels are compiled once (numba): say so while it happens, and keep its time apart.

The first run after an install, an upgrade or a source edit compiles the loop's kernels (tens of seconds on
2 cores); later runs load them from numba's cache (``~/.cache/vsc-robot/numba-<digest>``, see
:mod:`vsc_robot`). :func:`compile_kernel` is the one place the loop compiles: it times every compile in
:data:`CLOCK`, so a run reports its loop time without the compile, and, when :func:`announce_to` has named a
stream (the command line does), prints one line there if a compile takes longer than half a second —
before the silence, not after it.
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass, field
from typing import TextIO

#: A compile shorter than this prints nothing (a cache load takes ~10-50 ms).
NOTICE_AFTER_S = 0.5


@dataclass
class CompileClock:
    """Seconds this process spent compiling (or loading from the cache) the loop's kernels.

    Attributes:
        seconds: Total, s.
        compiled: Kernels compiled or loaded.
        by_kernel: Seconds per kernel name.
    """

    seconds: float = 0.0
    compiled: int = 0
    by_kernel: dict[str, float] = field(default_factory=dict)


CLOCK = CompileClock()
_stream: TextIO | None = None
_announced = False


def announce_to(stream: TextIO | None) -> None:
    """Print the compile notice on ``stream`` (None: stay silent, the default for library use and workers)."""
    global _stream
    _stream = stream


def _notice() -> None:
    global _announced
    if _stream is None or _announced:
        return
    _announced = True
    where = os.environ.get("NUMBA_CACHE_DIR", "numba's cache")
    try:
        print(f"vsc-robot: compiling the loop's kernels (once after an install, an upgrade or a source edit; "
              f"about 15-40 s on 2 cores); later runs load them from {where}", file=_stream, flush=True)
    except (OSError, ValueError):  # a closed or broken stream: the notice is a courtesy, never an error
        pass


def compile_kernel(dispatcher, signature: tuple):
    """``dispatcher.compile(signature)``, timed into :data:`CLOCK`, with the notice if it takes a while.

    Args:
        dispatcher: A numba dispatcher (an ``@numba.njit`` function).
        signature: The argument types (``numba.typeof`` of each argument).

    Returns:
        The compiled entry point (what ``compile`` returns).
    """
    timer = threading.Timer(NOTICE_AFTER_S, _notice)
    timer.daemon = True
    t0 = time.perf_counter()
    timer.start()
    try:
        return dispatcher.compile(signature)
    finally:
        timer.cancel()
        dt = time.perf_counter() - t0
        CLOCK.seconds += dt
        CLOCK.compiled += 1
        name = getattr(dispatcher, "__name__", "kernel")
        CLOCK.by_kernel[name] = CLOCK.by_kernel.get(name, 0.0) + dt


#: Arguments the loop's kernels take as compile-time literals: the part kinds' codes, so that the dispatch
#: (``estimators.update``, ``laws.command``: numba overloads) holds only the run's own estimator and law.
LITERAL_ARGS = ("est_kind", "law_kind")


def compile_for(kernel, *args):
    """The compiled entry point of ``kernel`` for these arguments (the kernel itself when numba is disabled).

    The argument types are resolved once (numba's dispatcher would resolve them on every call, ~0.02 us per
    argument); the arguments named in :data:`LITERAL_ARGS` are typed as their literal values.
    """
    import numba

    if getattr(kernel, "compile", None) is None or numba.config.DISABLE_JIT:
        return kernel
    names = kernel.py_func.__code__.co_varnames[:len(args)]
    signature = tuple(numba.types.literal(int(a)) if name in LITERAL_ARGS else numba.typeof(a)
                      for name, a in zip(names, args))
    return compile_kernel(kernel, signature)
