"""numpy's PCG64 stream and ziggurat normals, inlined in numba kernels.

:func:`standard_normal` returns the values of ``numpy.random.Generator(PCG64).
standard_normal()``, bit for bit, from a PCG64 state held in four ``uint64`` (state
high, state low, increment high, increment low): the 128-bit LCG step ``s = s a + c``
with numpy's multiplier, the XSL-RR output ``rotr(hi ^ lo, hi >> 58)``, and numpy's
ziggurat (Marsaglia and Tsang, with numpy's tables, ``random_standard_normal`` in
``numpy/random/src/distributions/distributions.c``).

Why not numba's own ``Generator`` support: it calls the bit generator through a function
pointer per draw and converts the 52-bit mantissa as an unsigned integer, and each call
of a kernel with a ``Generator`` argument pays numba's type inspection of it. Inlined,
with the state in registers and the rare rejection path out of line, a normal takes
3.8 ns against 4.7 ns in a tight loop (``scripts/bench_sim.py --json``,
``standard_normal_ns``), and more is saved inside the disturbance kernel, which draws
six per sample. ``tests/test_pcg64.py`` checks the stream against numpy's, tails
included.
"""

from __future__ import annotations

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic
from numba.np.random._constants import fi_double, ki_double, wi_double, ziggurat_nor_inv_r, ziggurat_nor_r

__all__ = ["fill_standard_normal", "get_state", "set_state", "standard_normal"]

MULTIPLIER = (2549297995355413924 << 64) + 4865540595714422341  # numpy's PCG_DEFAULT_MULTIPLIER_128
_MASK64 = (1 << 64) - 1
_WI = np.array(wi_double, dtype=np.float64)  # numpy's ziggurat tables (numba's copy)
_KI = np.array(ki_double, dtype=np.uint64).view(np.int64)  # all < 2**53: signed compares
_FI = np.array(fi_double, dtype=np.float64)
_U = numba.uint64
_TO_DOUBLE = 1.0 / 9007199254740992.0  # 2**-53


@intrinsic
def _lcg_step(typingctx, hi, lo, inc_hi, inc_lo):
    """``s * MULTIPLIER + inc`` mod 2**128 on (high, low) uint64 halves, in LLVM i128."""
    u64 = types.uint64
    sig = types.UniTuple(u64, 2)(u64, u64, u64, u64)

    def codegen(context, builder, signature, args):
        i128, i64 = ir.IntType(128), ir.IntType(64)
        shift = ir.Constant(i128, 64)

        def join(h, l):
            return builder.or_(builder.shl(builder.zext(h, i128), shift), builder.zext(l, i128))

        s = builder.add(builder.mul(join(args[0], args[1]), ir.Constant(i128, MULTIPLIER)),
                        join(args[2], args[3]))
        high = builder.trunc(builder.lshr(s, shift), i64)
        return context.make_tuple(builder, signature.return_type, [high, builder.trunc(s, i64)])

    return sig, codegen


@numba.njit(inline="always")
def next_uint64(hi, lo, inc_hi, inc_lo):
    """One PCG64 draw: ``(hi, lo, value)`` with the advanced state."""
    hi, lo = _lcg_step(hi, lo, inc_hi, inc_lo)  # type: ignore[call-arg]  # numba intrinsic: typingctx is numba's
    x = hi ^ lo
    rot = hi >> _U(58)
    return hi, lo, (x >> rot) | (x << ((_U(64) - rot) & _U(63)))


@numba.njit(inline="always")
def _next_double(hi, lo, inc_hi, inc_lo):
    hi, lo, r = next_uint64(hi, lo, inc_hi, inc_lo)
    return hi, lo, (r >> _U(11)) * _TO_DOUBLE


@numba.njit
def _reject(hi, lo, inc_hi, inc_lo, idx, rabs, x):
    """The ziggurat's rare path (about 1.2 % of draws): wedge test or tail.
    Returns ``(hi, lo, value, accepted)``."""
    if idx == 0:  # tail beyond r
        while True:
            hi, lo, d = _next_double(hi, lo, inc_hi, inc_lo)
            xx = -ziggurat_nor_inv_r * np.log1p(-d)
            hi, lo, d = _next_double(hi, lo, inc_hi, inc_lo)
            yy = -np.log1p(-d)
            if yy + yy > xx * xx:
                if (rabs >> 8) & 1:
                    return hi, lo, -(ziggurat_nor_r + xx), True
                return hi, lo, ziggurat_nor_r + xx, True
    hi, lo, d = _next_double(hi, lo, inc_hi, inc_lo)
    if (_FI[idx - 1] - _FI[idx]) * d + _FI[idx] < np.exp(-0.5 * x * x):
        return hi, lo, x, True
    return hi, lo, x, False


@numba.njit(inline="always")
def standard_normal(hi, lo, inc_hi, inc_lo):
    """One standard normal: ``(hi, lo, value)``, numpy's ``standard_normal()`` value."""
    while True:
        hi, lo, r = next_uint64(hi, lo, inc_hi, inc_lo)
        idx = np.int64(r & _U(0xFF))
        r >>= _U(8)
        rabs = np.int64((r >> _U(1)) & _U(0x000FFFFFFFFFFFFF))  # < 2**52: exact as int64
        x = float(rabs) * _WI[idx]
        if r & _U(1):
            x = -x
        if rabs < _KI[idx]:
            return hi, lo, x
        hi, lo, x, accepted = _reject(hi, lo, inc_hi, inc_lo, idx, rabs, x)
        if accepted:
            return hi, lo, x


@numba.njit(cache=True, nogil=True)
def fill_standard_normal(state: np.ndarray, out: np.ndarray) -> None:
    """Fill the C-contiguous float64 array ``out`` with standard normals drawn from
    ``state`` (uint64[4], advanced in place), in C order."""
    hi, lo, inc_hi, inc_lo = state[0], state[1], state[2], state[3]
    flat = out.reshape(-1)
    for k in range(flat.size):
        hi, lo, flat[k] = standard_normal(hi, lo, inc_hi, inc_lo)
    state[0], state[1] = hi, lo


def get_state(generator: np.random.Generator) -> np.ndarray:
    """The PCG64 state of ``generator`` as uint64[4] (state high, low, increment high, low).

    Raises
    ------
    TypeError
        If the generator's bit generator is not PCG64.
    """
    bg = generator.bit_generator
    if not isinstance(bg, np.random.PCG64):
        raise TypeError(f"need a PCG64 generator (numpy.random.default_rng), got {type(bg).__name__}")
    s = bg.state["state"]
    return np.array([s["state"] >> 64, s["state"] & _MASK64, s["inc"] >> 64, s["inc"] & _MASK64], dtype=np.uint64)


def set_state(generator: np.random.Generator, state: np.ndarray) -> None:
    """Put the uint64[4] ``state`` back into ``generator`` (PCG64)."""
    st = [int(v) for v in state]
    generator.bit_generator.state = {"bit_generator": "PCG64", "has_uint32": 0, "uinteger": 0,
                                     "state": {"state": (st[0] << 64) | st[1], "inc": (st[2] << 64) | st[3]}}
