"""Gains that follow from an identified rate loop (pure; docs/identify.md).

The shipped gains (configs/controllers.toml) are tuned on the bundled ideal vehicle, whose rate
loop answers a setpoint with a mean delay (dead time + lag) of about `TUNED_MEAN_DELAY_S`. A
loop closed around a rate loop that is D slower loses w D of phase at its crossover w, so a
slower rate loop is flown with every attitude gain scaled by s = TUNED / D (the same phase at the
crossover), and the position layer scaled by s as well, so that it stays as many times slower
than the attitude layer as it was tuned to be. s is never above 1: a faster rate loop keeps the
shipped gains, which the paper's figures were made with.

The other side of the trade is the estimate's noise: a position loop of bandwidth w follows the
estimate's wander below w (and that wander is then error against the world). The scaled
position layers here stay below about 1 Hz, so they follow the wander below ~0.1-1 Hz that
every loop follows and little of the 1-10 Hz band (`estimate.wander_1_to_10_hz_m` says how much
there is to follow).
"""
from __future__ import annotations

import dataclasses

from quadlink.base.gains import load_gains

TUNED_MEAN_DELAY_S = 0.045  # the bundled vehicle's roll/pitch: 0 ms + 40 ms lag (+ the 250 Hz loop)
# Scaled by s (vectors) and s^2 (an integral gain), per law family; the rest keep their values.
SCALED = ("c0_att_1_s", "c1_init_att_rad_s2", "c1_max_att_rad_s2", "a0_att_1_s", "a1_att_1_s", "att_p_1_s",
          "c0_pos_1_s", "c1_init_pos_m_s2", "c1_max_pos_m_s2", "a0_pos_1_s", "a1_pos_1_s", "pos_p_1_s",
          "vel_p_1_s")
SCALED_SQUARED = ("vel_i_1_s2",)
LAWS = ("bsc", "absmc", "absmc-ext", "absmc-bias", "absmc-robust", "pid")


def gain_scale(mean_delay_s: float) -> float:
    return min(1.0, TUNED_MEAN_DELAY_S / mean_delay_s) if mean_delay_s > 0 else 1.0


def scaled_gains(mean_delay_s: float) -> dict[str, dict]:
    """law -> {field: value} for the gains that change (empty when s = 1)."""
    s = gain_scale(mean_delay_s)
    if s >= 1.0:
        return {}
    out = {}
    for law in LAWS:
        g = load_gains(law)
        table = {}
        for f in dataclasses.fields(g):
            k = s if f.name in SCALED else s * s if f.name in SCALED_SQUARED else None
            if k is not None:
                table[f.name] = [round(k * v, 4) for v in getattr(g, f.name)]
        out[law] = table
    return out
