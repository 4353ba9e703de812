"""Counter-based random numbers for numba kernels.

The sensors draw noise inside parallel kernels. A counter-based generator (a SplitMix64
hash of ``(key, counter, index)``) gives every pixel of every env its own stream that does
not depend on the thread schedule or on the other envs, so ``reset(seed=...)`` is
reproducible and env ``i`` of a batch sees the same noise as the same env run alone.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_GOLD = np.uint64(0x9E3779B97F4A7C15)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S11 = np.uint64(11)
_SCALE = 1.0 / 9007199254740992.0  # 2**-53


@nb.njit(cache=True, inline="always")
def mix64(z: np.uint64) -> np.uint64:
    """SplitMix64 finaliser: a bijective 64-bit hash."""
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


@nb.njit(cache=True, inline="always")
def uniform(key: np.uint64, counter: np.uint64, index: np.uint64) -> float:
    """A uniform float in ``(0, 1)`` for one ``(key, counter, index)`` triple."""
    h = mix64(key ^ mix64(counter * _GOLD + index))
    return (float(h >> _S11) + 0.5) * _SCALE


@nb.njit(cache=True, inline="always")
def normal(key: np.uint64, counter: np.uint64, index: np.uint64) -> float:
    """A standard normal deviate (Box-Muller on two hashed uniforms)."""
    u1 = uniform(key, counter, index * np.uint64(2))
    u2 = uniform(key, counter, index * np.uint64(2) + np.uint64(1))
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


NORMAL_TABLE_BITS = 12
NORMAL_TABLE = np.random.default_rng(20240612).standard_normal(1 << NORMAL_TABLE_BITS)
"""A fixed table of 4096 standard normals (32 KiB: stays in L1 cache); one 64-bit hash picks a
deviate (low 12 bits) and two uniforms (bits 16..39 and 40..63)."""
NORMAL_MASK = np.uint64((1 << NORMAL_TABLE_BITS) - 1)
_MASK24 = np.uint64(0xFFFFFF)
_S16 = np.uint64(16)
_S40 = np.uint64(40)
_INV24 = 1.0 / 16777216.0


@nb.njit(cache=True, inline="always")
def hash3(key: np.uint64, counter: np.uint64, index: np.uint64) -> np.uint64:
    """One 64-bit hash of ``(key, counter, index)`` (a single SplitMix64 round)."""
    return mix64(key + counter * _GOLD + index * _M2)


@nb.njit(cache=True, inline="always")
def hash_uniform_a(h: np.uint64) -> float:
    """Uniform in [0, 1) from bits 16..39 of a hash."""
    return float((h >> _S16) & _MASK24) * _INV24


@nb.njit(cache=True, inline="always")
def hash_uniform_b(h: np.uint64) -> float:
    """Uniform in [0, 1) from bits 40..63 of a hash."""
    return float(h >> _S40) * _INV24
