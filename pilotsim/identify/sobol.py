"""Scrambled Sobol' points, the same numbers as ``scipy.stats.qmc.Sobol(d, scramble=True, rng=...)``.

Why a copy: importing ``scipy.stats`` (for ``qmc``) costs about 0.3-0.8 s, more than the whole
``fast`` fit, and ``pilotsim identify`` is a short-lived process. This module reproduces scipy's
algorithm step for step (Joe-Kuo direction numbers read from scipy's own data file, left linear
matrix scramble plus a digital shift drawn from the same random stream, Gray-code order), so the
screening points and the fits are unchanged; ``tests/test_identify.py`` checks equality with scipy.
Where scipy's data file cannot be found, scipy's engine is used.
"""

from __future__ import annotations

import os

import numpy as np

BITS = 30
_DIRECTIONS: tuple[np.ndarray, np.ndarray] | None = None


def _direction_numbers() -> tuple[np.ndarray, np.ndarray] | None:
    global _DIRECTIONS
    if _DIRECTIONS is None:
        import scipy

        path = os.path.join(os.path.dirname(scipy.__file__), "stats", "_sobol_direction_numbers.npz")
        if not os.path.exists(path):
            return None
        with np.load(path) as dns:
            _DIRECTIONS = (dns["poly"].astype(np.uint64), dns["vinit"].astype(np.uint64))
    return _DIRECTIONS


_V_CACHE: dict[int, np.ndarray] = {}


def _initial_v(d: int, poly: np.ndarray, vinit: np.ndarray) -> np.ndarray:
    """The unscrambled direction numbers, (d, BITS) integers (scipy's ``_initialize_v``)."""
    if d in _V_CACHE:
        return _V_CACHE[d]
    v = [[1] * BITS]
    for k in range(1, d):
        p = int(poly[k])
        m = p.bit_length() - 1
        row = [int(x) for x in vinit[k, :m]] + [0] * (BITS - m)
        for j in range(m, BITS):
            newv = row[j - m]
            pow2 = 1
            for i in range(m):
                pow2 <<= 1
                if (p >> (m - 1 - i)) & 1:
                    newv ^= pow2 * row[j - i - 1]
            row[j] = newv
        v.append(row)
    out = np.array([[x << (BITS - 1 - j) for j, x in enumerate(row)] for row in v], dtype=np.int64)
    _V_CACHE[d] = out
    return out


_MSB_FIRST = np.int64(1) << np.arange(BITS - 1, -1, -1, dtype=np.int64)  # bit weights, most significant first


def sobol_points(d: int, n: int, rng: np.random.Generator) -> np.ndarray:
    """The first ``n`` scrambled Sobol' points in [0, 1)^d; ``rng`` as scipy's ``rng`` argument."""
    tables = _direction_numbers()
    if tables is None or d > tables[0].size or n < 1:
        from scipy.stats import qmc

        return qmc.Sobol(d, scramble=True, rng=rng).random(n)
    # scipy spawns a generator of its own from the one given, then draws the shift and the scramble
    bg = rng.bit_generator
    seed_seq = getattr(bg, "seed_seq", None) or bg._seed_seq
    own = np.random.Generator(type(bg)(seed_seq.spawn(1)[0]))
    shift_bits = own.integers(2, size=(d, BITS), dtype=np.uint32).astype(np.int64)
    shift = shift_bits @ (np.int64(1) << np.arange(BITS, dtype=np.int64))
    ltm = np.tril(own.integers(2, size=(d, BITS, BITS), dtype=np.uint32)).astype(np.int64)
    ltm[:, np.arange(BITS), np.arange(BITS)] = 1
    # left linear matrix scramble over GF(2): bits of sv[k, j] (MSB first) = ltm[k] @ bits of v[k, j]
    v = _initial_v(d, *tables)
    vbits = (v[:, :, None] & _MSB_FIRST) != 0  # (d, j, i)
    t = np.einsum("kpi,kji->kjp", ltm, vbits.astype(np.int64)) & 1
    sv = t @ _MSB_FIRST  # (d, BITS)
    # point k is the shift XOR the direction numbers of the bits set in the Gray code of k
    k = np.arange(n, dtype=np.int64)
    gray = k ^ (k >> 1)
    quasi = np.broadcast_to(shift, (n, d)).copy()
    for b in range(max(int(n - 1).bit_length(), 1)):
        on = ((gray >> b) & 1).astype(bool)
        quasi[on] ^= sv[:, b]
    return quasi * (1.0 / 2**BITS)


def scale(sample: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """``scipy.stats.qmc.scale``: the unit cube onto [lower, upper]."""
    return sample * (upper - lower) + lower
