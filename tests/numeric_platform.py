"""What float results can depend on besides the code: NumPy's version and the SIMD path it
dispatches to (its float32 exp, cos and power, and its float64 sin, cos and exp, differ in
the last bit between them). The bit-for-bit pins of the tests say which platform they were
taken on."""

from __future__ import annotations

import platform

import numpy as np


def numpy_platform() -> str:
    """``numpy VERSION, MACHINE SIMD``, SIMD the widest path NumPy dispatches to here."""
    from numpy._core._multiarray_umath import __cpu_features__ as cpu

    simd = next((f for f in ("AVX512_SKX", "AVX2", "SSE42", "ASIMD") if cpu.get(f)), "baseline")
    return f"numpy {np.__version__}, {platform.machine()} {simd}"
