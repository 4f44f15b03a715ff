"""The CRC-32 of a file from the CRC-32s of the pieces it was written in, without reading it again.

Why: a run's ``trajectory.npz`` (12.4 MB for a 5 s thesis run) carries the CRC-32 of every array (the zip
format stores one per member, and numpy's reader checks it); its manifest entry needs a check of the whole
file. Hashing the file once more for the manifest (SHA-256, ~1.4 GB/s here) cost ~10 ms a run, 7 % of a sweep
run's loop. :class:`CrcWriter` writes a file in pieces and keeps its CRC-32 as it goes: the small pieces (zip
headers) are hashed, the large ones (an array whose CRC the zip member needed anyway) are joined by
:func:`crc32_combine` (zlib's crc32_combine: ``crc32(a + b)`` from ``crc32(a)``, ``crc32(b)`` and
``len(b)``, a multiplication by x^(8 len b) modulo the CRC polynomial; microseconds, whatever ``len(b)``).

:func:`crc32` is ``zlib.crc32`` (the same value for every input), computed by carry-less multiplication
(PCLMULQDQ folding, compiled by numba) where the CPU has it: zlib 1.2.13's table loop runs at ~4 GB/s here,
~3 ms of a run's 12.4 MB, a third of the per-run overhead; the folding kernel at ~12 GB/s (xmm) to ~50 GB/s (zmm).

A CRC-32 detects every error burst up to 32 bits and any other damage but with odds of 2^-32: a check
against accidental damage (a truncated or corrupted file), not against someone forging a file -- the manifest
it goes into is not signed either.
"""

from __future__ import annotations

import functools
import zlib

_POLY = 0xEDB88320  # the reflected CRC-32 polynomial (zlib, zip, PNG)


def _multmodp(a: int, b: int) -> int:
    """a(x) b(x) modulo the polynomial, reflected bit order (zlib's multmodp)."""
    m, p = 1 << 31, 0
    while True:
        if a & m:
            p ^= b
            if (a & (m - 1)) == 0:
                break
        m >>= 1
        b = (b >> 1) ^ _POLY if b & 1 else b >> 1
    return p


def _x2n_table() -> tuple[int, ...]:
    """x^(2^k) modulo the polynomial, k = 0..31 (zlib's x2n_table)."""
    out, p = [], 1 << 30  # x^1
    for _ in range(32):
        out.append(p)
        p = _multmodp(p, p)
    return tuple(out)


_X2N = _x2n_table()


@functools.lru_cache(maxsize=64)
def _x8nmodp(n: int) -> int:
    """x^(8 n) modulo the polynomial (zlib's x2nmodp(n, 3)); cached: a trajectory's arrays share a few lengths."""
    p, k = 1 << 31, 3  # x^0
    while n:
        if n & 1:
            p = _multmodp(_X2N[k & 31], p)
        n >>= 1
        k += 1
    return p


def crc32_combine(crc1: int, crc2: int, len2: int) -> int:
    """``zlib.crc32(a + b)`` from ``crc1 = zlib.crc32(a)``, ``crc2 = zlib.crc32(b)`` and ``len2 = len(b)``."""
    if len2 <= 0:
        return crc1
    return _multmodp(_x8nmodp(len2), crc1) ^ crc2


class CrcWriter:
    """A binary file written in pieces whose CRC-32 (``crc``) and size (``size``, bytes) are kept as it goes.

    Args:
        f: An open binary file, positioned at its start.
    """

    def __init__(self, f):
        self.f = f
        self.crc = 0
        self.size = 0

    def write(self, data, crc: int | None = None) -> None:
        """Writes ``data`` (a bytes-like object: no copy); ``crc``: its CRC-32, if the caller has it already."""
        view = memoryview(data).cast("B")
        self.crc = zlib.crc32(view, self.crc) if crc is None else crc32_combine(self.crc, crc, view.nbytes)
        self.f.write(view)
        self.size += view.nbytes


# ---------------------------------------------------------------------------------------------------------------
# crc32: zlib.crc32's value, by carry-less multiplication (PCLMULQDQ) where the CPU has it.
#
# The CRC of a message M(x) is M(x) x^32 mod P(x) (bits reflected: bit 0 of a byte is the highest power). A
# 128-bit block B followed by k more bits contributes B(x) x^k mod P, and a block splits into its 64-bit halves,
# so a running 128-bit remainder R = (lo, hi) moves d bits on as clmul(lo, x^(d+32) mod P) ^ clmul(hi, x^(d-32)
# mod P) (in the reflected order, with the 32 bits of the CRC's x^32 shift): two 64 x 33-bit carry-less products,
# a 96-bit result that is xor-ed into the block d bits on ("folding"). Four remainders fold 4 x 128 bits at a
# time (independent chains: the multiplier's latency is hidden), are folded into one, which folds 128 bits at a
# time, and the last 128 bits are reduced to 32 by two more folds and a Barrett reduction (quotient by clmul
# with floor(x^64 / P), product by P). Intel, "Fast CRC Computation for Generic Polynomials Using PCLMULQDQ
# Instruction" (2009); the constants are Linux's crc32-pclmul_asm.S (zlib-ng's crc32_fold_pclmulqdq has the
# same), recomputed by :func:`fold_constants` (the tests compare). Where the CPU has VPCLMULQDQ (AVX2: ymm,
# AVX-512: zmm), each of the four remainders is a vector of 2 or 4 blocks, folded 4 x 256 or 4 x 512 bits at a
# time with that distance's constants (zlib-ng's crc32_vpclmulqdq does the same): 2 or 4 products an instruction.

#: Fold by 4 x 128 bits: x^(512+32), x^(512-32) mod P, reflected, shifted up a bit (Linux: R1, R2).
_K1, _K2 = 0x154442BD4, 0x1C6E41596
#: Fold by 128 bits: x^(128+32), x^(128-32) mod P (R3, R4).
_K3, _K4 = 0x1751997D0, 0x0CCAA009E
#: 96 -> 64 bits: x^64 mod P (R5).
_K5 = 0x163CD6124
#: Barrett reduction: P itself and mu = floor(x^64 / P), reflected (Linux: P', u').
_P_BARRETT, _MU_BARRETT = 0x1DB710641, 0x1F7011641

_MASK32 = 0xFFFFFFFF
#: Inputs below this many bytes go to zlib.crc32: the wrapper's views and numba's dispatch cost ~2 us, what
#: zlib's table loop (~4 GB/s) needs for 8 KB (measured: zlib 1.2 / 2.4 / 4.5 us, crc32 2.2 / 2.3 / 2.5 us at
#: 4 / 8 / 16 KB on zmm). At least 256: the kernel reads its 4 vectors of up to 4 blocks before it tests a length.
SMALL_BYTES = 8192


def fold_constants(distance_bits: int) -> tuple[int, int]:
    """The fold constants for moving a 128-bit remainder ``distance_bits`` on: x^(d+32) and x^(d-32) mod P.

    In zlib's reflected bit order (x^0 is bit 31), shifted up one bit (a reflected carry-less product comes out
    one bit low); ``d`` a multiple of 8. fold_constants(512) and (128) are Linux's R1, R2 and R3, R4.
    """
    return _x8nmodp((distance_bits + 32) // 8) << 1, _x8nmodp((distance_bits - 32) // 8) << 1


def pclmul_lanes(machine: str, cpu_features: dict | None, jit_disabled: bool, cpu_overridden: bool = False) -> int:
    """How many 128-bit blocks the folding kernel multiplies per instruction here; 0: no kernel, zlib.crc32.

    4: VPCLMULQDQ on zmm (avx512f), 2: on ymm (avx2), 1: PCLMULQDQ on xmm; 0 where the CPU is not x86-64 or
    lacks pclmul, or numba would not compile for this CPU (NUMBA_DISABLE_JIT=1: the njit functions would run as
    Python; NUMBA_CPU_NAME / NUMBA_CPU_FEATURES set: code for another CPU, which need not have pclmul). Pure
    (the caller passes what it found), so that the decision is made, and tested, without compiling anything:
    an aarch64 install never reaches the x86 intrinsic.

    Args:
        machine: ``platform.machine()``.
        cpu_features: ``llvmlite.binding.get_host_cpu_features()`` as a dict (feature name -> bool), or None if
            it could not be read.
        jit_disabled: ``numba.config.DISABLE_JIT``.
        cpu_overridden: ``numba.config.CPU_NAME`` or ``numba.config.CPU_FEATURES`` is set.
    """
    if jit_disabled or cpu_overridden or machine.lower() not in ("x86_64", "amd64") or not cpu_features:
        return 0
    if not cpu_features.get("pclmul") or not cpu_features.get("sse2", True):
        return 0
    if cpu_features.get("vpclmulqdq") and cpu_features.get("avx512f"):
        return 4
    if cpu_features.get("vpclmulqdq") and cpu_features.get("avx2"):
        return 2
    return 1


def _host_pclmul_lanes() -> int:
    import platform

    try:
        import numba
        import llvmlite.binding as llvm

        features = dict(llvm.get_host_cpu_features())
        disabled = bool(numba.config.DISABLE_JIT)
        overridden = bool(numba.config.CPU_NAME or numba.config.CPU_FEATURES)
    except Exception:  # no numba, or llvmlite cannot read the host's features: zlib.crc32
        return 0
    return pclmul_lanes(platform.machine(), features, disabled, overridden)


#: Decided at import, before anything compiles (the kernels below compile on their first call only).
LANES = _host_pclmul_lanes()
PCLMUL = LANES > 0


def crc32_fallback(data, value: int = 0) -> int:
    """The portable path: ``zlib.crc32(data, value)`` (used without pclmul, with the JIT off, and for small inputs)."""
    return zlib.crc32(data, value)


if PCLMUL:
    import numpy as np
    from llvmlite import ir
    from numba import njit, types
    from numba.core import cgutils
    from numba.extending import intrinsic

    @intrinsic
    def _clmul(typingctx, a, b):
        """The 128-bit carry-less product of two uint64 as (low, high) uint64: ``llvm.x86.pclmulqdq`` (imm 0x00)."""
        sig = types.UniTuple(types.uint64, 2)(types.uint64, types.uint64)

        def codegen(context, builder, signature, args):
            i64, i32 = ir.IntType(64), ir.IntType(32)
            v2 = ir.VectorType(i64, 2)
            zero, one = ir.Constant(i32, 0), ir.Constant(i32, 1)
            va = builder.insert_element(ir.Constant(v2, None), args[0], zero)
            vb = builder.insert_element(ir.Constant(v2, None), args[1], zero)
            fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(v2, [v2, v2, ir.IntType(8)]),
                                                "llvm.x86.pclmulqdq")
            r = builder.call(fn, [va, vb, ir.Constant(ir.IntType(8), 0)])
            return context.make_tuple(builder, signature.return_type,
                                      [builder.extract_element(r, zero), builder.extract_element(r, one)])

        return sig, codegen

    def _fold_codegen(lanes: int):
        """The codegen of ``_fold_words_x<lanes>`` on vectors of ``lanes`` 128-bit blocks (1: pclmulqdq on xmm; 2,
        4: the VPCLMULQDQ forms on ymm, zmm; ``lanes`` products per instruction)."""
        intrinsic_name = {1: "llvm.x86.pclmulqdq", 2: "llvm.x86.pclmulqdq.256", 4: "llvm.x86.pclmulqdq.512"}[lanes]
        k_far = fold_constants(4 * lanes * 128)  # the four accumulators' fold: 4 vectors of `lanes` blocks

        def codegen(context, builder, signature, args):
            i64, i32, i8 = ir.IntType(64), ir.IntType(32), ir.IntType(8)
            v2, vw = ir.VectorType(i64, 2), ir.VectorType(i64, 2 * lanes)
            clmul1 = cgutils.get_or_insert_function(builder.module, ir.FunctionType(v2, [v2, v2, i8]),
                                                    "llvm.x86.pclmulqdq")
            clmulw = cgutils.get_or_insert_function(builder.module, ir.FunctionType(vw, [vw, vw, i8]), intrinsic_name)
            lo_lo, hi_hi = ir.Constant(i8, 0x00), ir.Constant(i8, 0x11)
            kw = ir.Constant(vw, [ir.Constant(i64, k) for k in k_far] * lanes)
            k34 = ir.Constant(v2, [ir.Constant(i64, _K3), ir.Constant(i64, _K4)])
            data = context.make_array(signature.args[0])(context, builder, value=args[0])
            base, m = data.data, builder.lshr(data.nitems, ir.Constant(i64, 4))  # m: whole 16-byte blocks
            one, step = ir.Constant(i64, 1), ir.Constant(i64, 4 * lanes)

            def load(j, vty):  # from the j-th 16-byte block on; a block is two little-endian words (low, high)
                ptr = builder.bitcast(builder.gep(base, [builder.shl(j, ir.Constant(i64, 4))]), vty.as_pointer())
                return builder.load(ptr, align=1, typ=vty)  # (any alignment: x86 vector loads need none)

            def fold(fn, x, k, d):  # x moved on by the fold k (low halves times k.lo, high halves times k.hi), xor d
                return builder.xor(builder.xor(builder.call(fn, [x, k, lo_lo]), builder.call(fn, [x, k, hi_hi])), d)

            seed = builder.insert_element(ir.Constant(vw, [ir.Constant(i64, 0)] * 2 * lanes), args[1],
                                          ir.Constant(i32, 0))
            x0 = [load(ir.Constant(i64, a * lanes), vw) for a in range(4)]
            x0[0] = builder.xor(x0[0], seed)
            entry = builder.block
            head4, body4, after4, head1, body1, after1 = (builder.append_basic_block(name) for name in (
                "fold4.head", "fold4.body", "fold4.end", "fold1.head", "fold1.body", "fold1.end"))
            builder.branch(head4)
            builder.position_at_end(head4)  # fold by 4 x lanes x 128 bits while 4 vectors are left
            i = builder.phi(i64)
            xs = [builder.phi(vw) for _ in range(4)]
            i.add_incoming(step, entry)
            for x, x_in in zip(xs, x0):
                x.add_incoming(x_in, entry)
            builder.cbranch(builder.icmp_signed("<=", builder.add(i, step), m), body4, after4)
            builder.position_at_end(body4)
            nxt = [fold(clmulw, x, kw, load(builder.add(i, ir.Constant(i64, a * lanes)), vw))
                   for a, x in enumerate(xs)]
            i.add_incoming(builder.add(i, step), body4)
            for x, x_new in zip(xs, nxt):
                x.add_incoming(x_new, body4)
            builder.branch(head4)
            builder.position_at_end(after4)  # the 4 lanes blocks, in their order in the message, into one
            lane = [ir.Constant(ir.VectorType(i32, 2), [2 * b, 2 * b + 1]) for b in range(lanes)]
            blocks = [x if lanes == 1 else builder.shuffle_vector(x, x, lane[b]) for x in xs for b in range(lanes)]
            y0 = blocks[0]
            for b in blocks[1:]:
                y0 = fold(clmul1, y0, k34, b)
            builder.branch(head1)
            builder.position_at_end(head1)  # fold by 128 bits while a block is left
            j = builder.phi(i64)
            y = builder.phi(v2)
            j.add_incoming(i, after4)
            y.add_incoming(y0, after4)
            builder.cbranch(builder.icmp_signed("<", j, m), body1, after1)
            builder.position_at_end(body1)
            y_new = fold(clmul1, y, k34, load(j, v2))
            j.add_incoming(builder.add(j, one), body1)
            y.add_incoming(y_new, body1)
            builder.branch(head1)
            builder.position_at_end(after1)
            return context.make_tuple(builder, signature.return_type, [builder.extract_element(y, ir.Constant(i32, 0)),
                                                                       builder.extract_element(y, ir.Constant(i32, 1))])

        return codegen

    def _fold_typer(lanes: int):
        def typer(typingctx, data, crc):
            if not (isinstance(data, types.Array) and data.dtype == types.uint8 and data.ndim == 1
                    and data.layout == "C"):
                return None
            return types.UniTuple(types.uint64, 2)(data, types.uint64), _fold_codegen(lanes)

        typer.__name__ = f"_fold_words_x{lanes}"
        return typer

    # _fold_words_x<lanes>(data, crc): the 128-bit remainder (low, high uint64) of the whole 16-byte blocks of
    # ``data`` (uint8[::1], m >= 4 lanes blocks; the bytes after the last block are left out), the register ``crc``
    # xor-ed into the first: fold by 4 vectors of ``lanes`` blocks, those 4 lanes blocks into one, fold by 128
    # bits. One LLVM loop of <2 lanes x i64> values: the remainders stay in vector registers (numba's uint64
    # scalars could not keep them there: each product's halves went through general registers, 3x slower).
    _fold_words_x1 = intrinsic(_fold_typer(1))
    _fold_words_x2 = intrinsic(_fold_typer(2))
    _fold_words_x4 = intrinsic(_fold_typer(4))

    @njit(cache=True, nogil=True, inline="always")
    def _reduce128(xl, xh):
        """The CRC register from the 128-bit remainder (xl, xh): two folds to 64 bits, then Barrett to 32."""
        m32, k4 = np.uint64(_MASK32), np.uint64(_K4)
        # 128 -> 96 bits: the low half times x^96 mod P (K4), xor the high half (shifted down 64 bits)
        a_lo, a_hi = _clmul(xl, k4)
        yl, yh = a_lo ^ xh, a_hi  # yh < 2^32
        # 96 -> 64 bits: the low 32 bits times x^64 mod P (K5), xor the rest (shifted down 32 bits)
        b_lo, _ = _clmul(yl & m32, np.uint64(_K5))
        z = ((yl >> np.uint64(32)) | (yh << np.uint64(32))) ^ b_lo
        # Barrett: quotient q = (z_low32 * mu)_low32, remainder = z ^ q * P; the CRC is in bits 32..63
        t, _ = _clmul(z & m32, np.uint64(_MU_BARRETT))
        t, _ = _clmul(t & m32, np.uint64(_P_BARRETT))
        return ((z ^ t) >> np.uint64(32)) & m32

    # _crc32_blocks_x<lanes>(data, crc): the CRC register after the whole 16-byte blocks of ``data`` ((n,) uint8,
    # C-contiguous, any alignment, n >= 64 lanes; the n % 16 bytes after them left out) from the register ``crc``
    # (an int: zlib's value complemented, < 2^32); complement the result for zlib's value. One function per
    # width (each compiles only if called).

    @njit(cache=True, nogil=True)
    def _crc32_blocks_x1(data, crc):
        xl, xh = _fold_words_x1(data, np.uint64(crc))
        return _reduce128(xl, xh)

    @njit(cache=True, nogil=True)
    def _crc32_blocks_x2(data, crc):
        xl, xh = _fold_words_x2(data, np.uint64(crc))
        return _reduce128(xl, xh)

    @njit(cache=True, nogil=True)
    def _crc32_blocks_x4(data, crc):
        xl, xh = _fold_words_x4(data, np.uint64(crc))
        return _reduce128(xl, xh)

    _KERNELS = {1: _crc32_blocks_x1, 2: _crc32_blocks_x2, 4: _crc32_blocks_x4}


def crc32(data, value: int = 0) -> int:
    """``zlib.crc32(data, value)``, the same value for every input, faster on large inputs where the CPU has
    PCLMULQDQ (12 MB: ~3x zlib 1.2.13 with 128-bit folding, ~12x with VPCLMULQDQ on zmm; on an AMD EPYC znver4).

    The whole 16-byte blocks go to the folding kernel (see the comment above; :data:`LANES` blocks a product),
    the last bytes that do not fill one to zlib.crc32, seeded with the kernel's value. Without pclmul (aarch64,
    old x86), with NUMBA_DISABLE_JIT=1 or NUMBA_CPU_NAME/NUMBA_CPU_FEATURES set, below :data:`SMALL_BYTES` and
    for a non-contiguous buffer (zlib's error): zlib.crc32 (:func:`crc32_fallback`).

    Args:
        data: a bytes-like object (bytes, memoryview, a C-contiguous numpy array's buffer), any length/alignment.
        value: the running CRC-32 (of the bytes before ``data``), as zlib.crc32 takes it.

    Returns:
        The CRC-32 of the bytes before and ``data``, an int in [0, 2^32).
    """
    if not PCLMUL:
        return zlib.crc32(data, value)
    view = memoryview(data)
    if view.nbytes < SMALL_BYTES or not view.c_contiguous:
        return zlib.crc32(data, value)  # (a non-contiguous buffer: zlib's own error)
    b = np.frombuffer(view, dtype=np.uint8)
    b.flags.writeable = False  # (a view of ours; one compiled signature, read-only, for bytes and arrays alike)
    crc = _KERNELS[LANES](b, zlib.crc32(b"", value) ^ _MASK32) ^ _MASK32  # (zlib.crc32(b"", v): v as zlib takes it)
    return zlib.crc32(b[b.shape[0] & ~15:], crc)
