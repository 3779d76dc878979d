"""The measurement noise of sim_bridge.noise.MeasurementNoise, drawn inside the compiled flight.

MeasurementNoise draws with CPython's `random.Random(seed).gauss`: Box-Muller on two `random()`
draws of the Mersenne Twister, the second value kept for the next call. Here the same
generator (MT19937, `genrand_res53`) runs compiled, one pair at a time as the flight needs it,
from the state `random.Random(seed).getstate()` gives: the same floats, with no array of a
whole flight's draws built beforehand (360 000 of them for a 30 s flight at 1 kHz with 12 noisy
channels). tests/test_engine.py pins the draws to MeasurementNoise.

State layout (`st`, float64, every value an integer below 2**32):
    st[0:624] the twister's words, st[624] its position, st[625] 1.0 when a spare value waits,
    st[626] the spare value
"""
from __future__ import annotations

import math
import random

import numpy as np
from numba import njit

from controllers import jit

jit.install()  # before this module's functions are decorated (controllers/jit.py says why)

N_MT = 624
N_STATE = 627
ST_POS, ST_HAS, ST_SPARE = 624, 625, 626
_M32 = 0xFFFFFFFF


def initial_state(seed) -> np.ndarray:
    """The generator state of `random.Random(seed)`, before its first draw."""
    words = random.Random(seed).getstate()[1]
    st = np.zeros(N_STATE)
    st[:625] = words[:625]
    return st


@njit(cache=True)
def _twist(st):
    for k in range(N_MT):
        y = (np.uint64(st[k]) & np.uint64(0x80000000)) | (np.uint64(st[(k + 1) % N_MT]) & np.uint64(0x7FFFFFFF))
        v = np.uint64(st[(k + 397) % N_MT]) ^ (y >> np.uint64(1))
        if y & np.uint64(1):
            v ^= np.uint64(0x9908B0DF)
        st[k] = float(v)
    st[ST_POS] = 0.0


@njit(cache=True)
def _next32(st) -> np.uint64:
    if st[ST_POS] >= N_MT:
        _twist(st)
    i = int(st[ST_POS])
    st[ST_POS] = i + 1
    y = np.uint64(st[i])
    y ^= y >> np.uint64(11)
    y ^= (y << np.uint64(7)) & np.uint64(0x9D2C5680)
    y ^= (y << np.uint64(15)) & np.uint64(0xEFC60000)
    y ^= y >> np.uint64(18)
    return y & np.uint64(_M32)


@njit(cache=True)
def uniform(st) -> float:
    """random.random(): 53 random bits from two words."""
    a = float(_next32(st) >> np.uint64(5))
    b = float(_next32(st) >> np.uint64(6))
    return (a * 67108864.0 + b) * (1.0 / 9007199254740992.0)


@njit(cache=True)
def gauss(st) -> float:
    """random.gauss(0, 1) as CPython computes it: the pair's first value now, the second kept."""
    if st[ST_HAS] != 0.0:
        st[ST_HAS] = 0.0
        return st[ST_SPARE]
    x2pi = uniform(st) * (2.0 * math.pi)
    g2rad = math.sqrt(-2.0 * math.log(1.0 - uniform(st)))
    st[ST_SPARE] = math.sin(x2pi) * g2rad
    st[ST_HAS] = 1.0
    return math.cos(x2pi) * g2rad
