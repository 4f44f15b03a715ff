"""vsc_robot.checksum.crc32 against zlib.crc32 (the independent reference: a table-driven implementation of the
same CRC), on every length class the folding kernel splits differently (below, at and above its 16-byte blocks,
its 64-byte fold-by-4 rounds and the small-input cut-off), from a non-zero running value and at every alignment.
"""

from __future__ import annotations

import zlib

import numpy as np
import pytest

from vsc_robot import checksum

SMALL = checksum.SMALL_BYTES  # (from here on the kernel; below, zlib.crc32)
LENGTHS = [0, 1, 15, 16, 17, 63, 64, 65, 127, 128, 129, 4095, 4096, 4097, SMALL - 1, SMALL, SMALL + 1, SMALL + 15,
           SMALL + 255, 65536 + 7, (1 << 20) + 3]


def _random_bytes(n: int, seed: int) -> bytes:
    return np.random.default_rng(seed).integers(0, 256, n, dtype=np.uint8).tobytes()


@pytest.mark.parametrize("n", LENGTHS)
def test_crc32_is_zlib_crc32_on_every_length(n):
    for seed in (0, 1):
        data = _random_bytes(n, seed)
        assert checksum.crc32(data) == zlib.crc32(data), (n, seed)
        for value in (1, 0xDEADBEEF, 0xFFFFFFFF):
            assert checksum.crc32(data, value) == zlib.crc32(data, value), (n, seed, value)


@pytest.mark.parametrize("n", [SMALL + 64, 65536 + 7, (1 << 20) + 3])
def test_crc32_on_unaligned_slices_and_array_buffers(n):
    raw = _random_bytes(n + 16, 7)
    for offset in range(1, 16):
        view = memoryview(raw)[offset:offset + n]
        assert checksum.crc32(view, 12345) == zlib.crc32(view, 12345), offset
    a = np.frombuffer(raw, dtype=np.uint8)[3:3 + 8 * (n // 8)].view(np.float64)  # (misaligned float64)
    assert checksum.crc32(a) == zlib.crc32(a)
    b = np.random.default_rng(3).standard_normal((n // 64, 8))  # 2-d, C-contiguous, as write_npz passes them
    assert checksum.crc32(memoryview(b.reshape(-1)).cast("B")) == checksum.crc32(b) == zlib.crc32(b)


def test_crc32_runs_on_from_a_running_value():
    """crc32(b, crc32(a)) = crc32(a + b): the way write_npz's pieces and the kernel's head/tail are joined."""
    a, b = _random_bytes(70001, 4), _random_bytes(90003, 5)
    assert checksum.crc32(b, checksum.crc32(a)) == zlib.crc32(a + b)
    assert checksum.crc32_combine(checksum.crc32(a), checksum.crc32(b), len(b)) == zlib.crc32(a + b)


@pytest.mark.parametrize("n", [0, 17, 4097, SMALL + 1, 65536 + 7])
def test_fallback_is_zlib_crc32(n):
    data = _random_bytes(n, 2)
    assert checksum.crc32_fallback(data, 99) == zlib.crc32(data, 99) == checksum.crc32(data, 99)


def test_non_contiguous_buffer_is_refused_as_zlib_refuses_it():
    a = np.zeros((64, 128))[:, ::2]
    with pytest.raises(Exception) as ref:
        zlib.crc32(a)
    with pytest.raises(type(ref.value), match=str(ref.value)):
        checksum.crc32(a)


def test_pclmul_decision_is_made_without_compiling():
    """aarch64 / no pclmul / NUMBA_DISABLE_JIT=1 / numba told another CPU -> zlib.crc32; from the platform alone."""
    assert checksum.pclmul_lanes("aarch64", {"pclmul": True}, False) == 0
    assert checksum.pclmul_lanes("arm64", {}, False) == 0
    assert checksum.pclmul_lanes("x86_64", {"pclmul": False, "vpclmulqdq": True, "avx512f": True}, False) == 0
    assert checksum.pclmul_lanes("x86_64", None, False) == 0
    assert checksum.pclmul_lanes("x86_64", {"pclmul": True}, True) == 0
    assert checksum.pclmul_lanes("x86_64", {"pclmul": True}, False, cpu_overridden=True) == 0
    assert checksum.pclmul_lanes("x86_64", {"pclmul": True, "sse2": True}, False) == 1
    assert checksum.pclmul_lanes("AMD64", {"pclmul": True, "vpclmulqdq": True, "avx2": True}, False) == 2
    assert checksum.pclmul_lanes("x86_64", {"pclmul": True, "vpclmulqdq": True, "avx2": True, "avx512f": True},
                                 False) == 4


def test_fold_constants_are_linux_crc32_pclmul_constants():
    """The constants computed from the polynomial (zlib's x^n mod P) are the published ones (crc32-pclmul_asm.S)."""
    assert checksum.fold_constants(4 * 128) == (checksum._K1, checksum._K2) == (0x154442BD4, 0x1C6E41596)
    assert checksum.fold_constants(128) == (checksum._K3, checksum._K4) == (0x1751997D0, 0x0CCAA009E)
    assert checksum._x8nmodp(8) << 1 == checksum._K5 == 0x163CD6124


def _host_lanes():
    return [lanes for lanes in (1, 2, 4) if 0 < lanes <= checksum.LANES]


@pytest.mark.parametrize("lanes", [1, 2, 4])
def test_folding_kernels_directly(lanes):
    """Each width's kernel (the CPU's widest is what crc32 uses; the narrower ones where another CPU stops) on
    whole 16-byte blocks from a seeded register, against zlib's register (the complement)."""
    if lanes not in _host_lanes():
        pytest.skip(f"this CPU (or numba's setting) gives {checksum.LANES} lanes")
    for n_blocks in (4 * lanes, 4 * lanes + 1, 8 * lanes - 1, 8 * lanes, 8 * lanes + 3, 4099):
        data = _random_bytes(16 * n_blocks, n_blocks)
        for offset in (0, 3):  # (a misaligned start: the kernel's vector loads assume no alignment)
            blocks = np.frombuffer(b"\x5a" * offset + data + b"tail", dtype=np.uint8)[offset:]  # (read-only, as crc32's)
            for value in (0, 0x12345678):
                reg = checksum._KERNELS[lanes](blocks, value ^ 0xFFFFFFFF)  # (the 4 bytes after the blocks left out)
                assert reg ^ 0xFFFFFFFF == zlib.crc32(data, value), (lanes, n_blocks, offset, value)
