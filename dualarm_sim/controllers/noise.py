"""Counter-based Gaussian noise: sample n of a seeded stream, with no generator state.

The same numbers as the compiled backend's ``dl_gaussian6`` (dualarm_sim/native/src/noise.h),
so a noisy run is the same run on either backend, and the only memory of the generator is
the sample counter (which the compiled backend keeps in mjData's plugin state):

    base   = splitmix64(splitmix64(seed) ^ stream)
    u(n,j) = ((splitmix64(base + 6 n + j) >> 11) + 0.5) 2^-53        in (0, 1), j = 0..5
    z[2i], z[2i+1] = sqrt(-2 ln u(n,2i)) (cos, sin)(2 pi u(n,2i+1))  (Box-Muller), i = 0..2

Integer arithmetic is modulo 2^64 (Python ints, masked), so the uniforms are exact; the
Gaussians use the C library's log/sqrt/cos/sin through `math`, like the C code.
"""

from __future__ import annotations

import math

import numpy as np

MASK = (1 << 64) - 1


def splitmix64(x: int) -> int:
    """One SplitMix64 output for the 64-bit input x (Steele, Lea & Flood 2014)."""
    z = (x + 0x9E3779B97F4A7C15) & MASK
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK
    return z ^ (z >> 31)


def stream_base(seed: int, stream: int) -> int:
    """The key of one stream of a seed (seed taken modulo 2^64)."""
    return splitmix64(splitmix64(seed & MASK) ^ stream)


def gaussian6(base: int, n: int) -> np.ndarray:
    """Six standard normal numbers of sample n >= 0 of the stream ``base``, (6,)."""
    out = np.empty(6)
    for i in range(3):
        k = (base + 6 * n + 2 * i) & MASK
        u1 = (float(splitmix64(k) >> 11) + 0.5) * 2.0**-53
        u2 = (float(splitmix64((k + 1) & MASK) >> 11) + 0.5) * 2.0**-53
        r = math.sqrt(-2.0 * math.log(u1))
        out[2 * i] = r * math.cos(6.283185307179586 * u2)
        out[2 * i + 1] = r * math.sin(6.283185307179586 * u2)
    return out
