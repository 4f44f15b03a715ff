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


# ----------------------------------------------------------------------------------------------------------------
# Arrays by address: a kernel called once per step pays numba's unboxing for every array argument (~0.05 us each,
# measured); the loop passes one table of addresses and shapes instead and the kernel rebuilds its arrays from it
# (numba.carray / numba.farray: no copy, no allocation). The caller keeps the arrays alive while the kernel runs.

#: Columns of an address table row: the array's address, its shape (unused trailing dimensions are 1), and for
#: a column-major matrix its leading dimension (elements between two columns: a block of a larger matrix).
ADDR, D0, D1, D2, LD = 0, 1, 2, 3, 4
TABLE_COLS = 5


def table_row(a) -> list[int]:
    """[address, d0, d1, d2, ld] of a float64 or int64 array of at most 3 dimensions (checked): C-contiguous, or
    a column-major matrix whose columns are contiguous (ld = its column stride in elements; d0 for the others)."""
    import numpy as np

    blockwise = a.ndim == 2 and a.strides[0] == a.itemsize and a.strides[1] >= a.shape[0] * a.itemsize
    if a.dtype not in (np.float64, np.int64) or a.ndim > 3 or not (a.flags.c_contiguous or blockwise):
        raise ValueError(f"address table: expected a contiguous float64/int64 array of <= 3 dimensions, got "
                         f"{a.dtype} shape {a.shape} strides {a.strides}")
    shape = list(a.shape) + [1] * (3 - a.ndim)
    ld = a.strides[1] // a.itemsize if blockwise else (a.shape[0] if a.ndim else 1)
    return [int(a.ctypes.data), *shape, int(ld)]


def _make_ptr_intrinsic(dtype):
    from numba import types
    from numba.extending import intrinsic

    @intrinsic
    def as_pointer(typingctx, addr):
        if not isinstance(addr, types.Integer):
            return None
        sig = types.CPointer(dtype)(addr)

        def codegen(context, builder, signature, args):
            return builder.inttoptr(args[0], context.get_value_type(signature.return_type))
        return sig, codegen
    return as_pointer


def _make_call_intrinsic():
    from llvmlite import ir
    from numba import types
    from numba.extending import intrinsic

    @intrinsic
    def call_void_pp(typingctx, fn, a, b):
        """Calls the C function ``void fn(void *, void *)`` at address ``fn`` (mj_step's signature)."""
        if not all(isinstance(x, types.Integer) for x in (fn, a, b)):
            return None
        sig = types.void(fn, a, b)

        def codegen(context, builder, signature, args):
            vp = ir.IntType(8).as_pointer()
            fnty = ir.FunctionType(ir.VoidType(), [vp, vp])
            f = builder.inttoptr(args[0], fnty.as_pointer())
            builder.call(f, [builder.inttoptr(args[1], vp), builder.inttoptr(args[2], vp)])
            return context.get_dummy_value()
        return sig, codegen
    return call_void_pp


import numba as _numba  # noqa: E402

f64_pointer = _make_ptr_intrinsic(_numba.types.float64)
i64_pointer = _make_ptr_intrinsic(_numba.types.int64)
call_void_pp = _make_call_intrinsic()
