"""The offline twin: a law flown at rate or attitude setpoints through the bundled vehicle's
inner loops, in one compiled call (docs/twin.md).

    fly(controller_name, scenario, setpoint="rates", vehicle=None, **overrides) -> SimResult

`engine._fly` hands the law's body moments straight to the mixer (the paper's setting, the
`torque` path). Here, as over MAVLink against the bundled vehicle in lockstep, each control
tick's Command is encoded as the companion encodes it (quadlink.companion.setpoints:
normalised thrust T = F / F_max with the F_max the companion derives from the served hover
thrust, body rates limited to QL_SP_RATE_MAX; at attitude, the desired attitude led by its
rate over the attitude P, the yaw rate as PX4's feed-forward), waits the vehicle's rate-loop
delay, and is flown by the vehicle's own compiled loops (sim_bridge.inner_kernel: derivative
filters, PX4's rate PID, the quaternion attitude P) at its 250 Hz on its own step count, then
thrust T F_max(truth) and the normalised torques go through the mixer (and the motor lag) into
the physics. tests/test_twin.py pins the encoding to the companion's and the flight to the
MAVLink lockstep flight.

What it leaves out (the companion's latency prediction, velocity blend, hover learning and trim;
the telemetry latency and estimate wander imperfections; ArduCopter's personality) is listed
in docs/twin.md.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numba import njit

from controllers import jit
from controllers import kernel as CK
from sim_bridge import inner_kernel as IK
from sim_bridge import kernel as SK
from sim_bridge.imperfections import Imperfections
from sim_bridge.inner import InnerGains

from quadlink.base.config import ConfigError
from quadlink.offline import engine as E
from quadlink.offline import noise_kernel as NK
from quadlink.offline.refs import reference
from quadlink.offline.results import SimResult

jit.install()  # before this module's functions are decorated (controllers/jit.py says why)

SETPOINTS = ("torque", "rates", "attitude")  # torque: engine._fly, the paper's setting
MODE_RATES, MODE_ATTITUDE = 1.0, 2.0
INNER_RATE_HZ = 250.0  # the bundled vehicle's control tick (sim_bridge.vehicle_config)

# twin parameters `tw` (what the vehicle and the companion's encoder are), by index
(W_MODE, W_TMAX_C, W_RATE_LIM, W_LEAD_X, W_LEAD_Y, W_INNER_EVERY, W_PHASE, W_INNER_DT,
 W_CUTOFF, W_TMAX_V, W_TN, W_DELAY, W_LAG, W_LAG_A, W_LAG_BETA, W_HOVER, W_RG, W_AG) = (
    0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 13, 14, 15, 16, 17, 18, 33)
N_TW = W_AG + IK.N_AG
# twin memory `tm`: the rate integrator, the derivative filters, the demand the loops fly
# (rates[3] or the attitude quaternion[4], yaw feed-forward, T), the last finite thrust,
# the motor lag's target and lagged rotors, whether the lag has started
M_INT, M_ST = 0, 3
M_DEM = M_ST + IK.N_ST
N_DEM = 6  # rates: (p, q, r, 0, 0, T); attitude: (q_sp[4], yaw feed-forward, T)
M_DEM_T = M_DEM + N_DEM - 1
M_LAST_T = M_DEM + N_DEM
M_LAG_TGT, M_LAG_S, M_LAG_ON = M_LAST_T + 1, M_LAST_T + 6, M_LAST_T + 11
N_TM = M_LAG_ON + 1
# the delayed demands: rows (release step, demand[N_DEM]); head and count in run[R_HEAD], run[R_N]
R_HEAD, R_N = 4, 5
N_RUN = 6
N_PEND_COLS = 1 + N_DEM


@dataclass(frozen=True)
class TwinVehicle:
    """What the twin takes from the bundled vehicle's config (sim.toml): its inner-loop
    gains, its imperfections and its body-rate limit (QL_SP_RATE_MAX)."""

    gains: InnerGains = InnerGains()
    imperfections: Imperfections = Imperfections()
    rate_limit_rad_s: float = 20.0
    source: str = "configs/sim.toml"


def load_twin_vehicle(path=None) -> TwinVehicle:
    """sim.toml (default: configs/sim.toml) as the twin flies it; refused: what it cannot fly."""
    from quadlink.base.config import where
    from sim_bridge.vehicle_config import PHYSICS_RATE_HZ, SIM_FILE, load_sim_config
    cfg = load_sim_config(path)
    p = cfg.path or SIM_FILE
    if cfg.autopilot != "px4":
        raise ConfigError(f"{where(p, 'autopilot')}: the offline twin flies the bundled vehicle's PX4 "
                          f"personality only, not {cfg.autopilot!r} (ArduCopter's GUIDED thrust, angle "
                          f"boost and attitude rates are not in it); set autopilot = \"px4\" or leave it out")
    imp = cfg.imperfections
    check_delays(imp, 1.0 / PHYSICS_RATE_HZ, lambda key: where(p, f"imperfections.{key}"))
    return TwinVehicle(cfg.gains, imp, cfg.limits.rate_max_rad_s, str(p))


def check_delays(imp: Imperfections, dt_s: float, at) -> None:
    """A delay or lag above zero but shorter than the physics step would round to nothing:
    refused, naming where it is set (`at(key)`)."""
    for key, why in (("rate_loop_delay_s", f"would be flown as {round(imp.rate_loop_delay_s / dt_s) * dt_s:g} s "
                                            f"(delays are whole steps)"),
                     ("motor_tau_s", "is a lag the steps cannot resolve")):
        v = getattr(imp, key)
        if 0.0 < v < dt_s:
            raise ConfigError(f"{at(key)}: {v:g} s is shorter than the physics step ({dt_s:g} s) and "
                              f"{why}; set it to 0 (none) or at least {dt_s:g} s")


def check_setpoint(setpoint: str, flag: str = "--setpoint") -> str:
    if setpoint not in SETPOINTS:
        from quadlink.base.config import suggest
        raise ConfigError(f"{flag} {setpoint!r}: unknown setpoint level{suggest(str(setpoint), SETPOINTS)} "
                          f"(torque: the law's moments straight to the mixer, the paper's setting; rates, "
                          f"attitude: through the bundled vehicle's inner loops)")
    return setpoint


# --------------------------------------------------------------------------- the encoding

@njit(cache=True)
def euler_to_quat(e0, e1, e2):
    """quadlink.base.frames.euler_to_quat, compiled (tests/test_twin.py pins the two)."""
    cr, sr = math.cos(0.5 * e0), math.sin(0.5 * e0)
    cp, sp = math.cos(0.5 * e1), math.sin(0.5 * e1)
    cy, sy = math.cos(0.5 * e2), math.sin(0.5 * e2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


@njit(cache=True)
def lead_attitude(q, phi, dphi, dth, lead_x, lead_y):
    """quadlink.companion.setpoints.lead_attitude, compiled (pinned to it by tests/test_twin.py)."""
    bx = 0.5 * dphi * lead_x
    by = 0.5 * math.cos(phi) * dth * lead_y
    n2 = bx * bx + by * by
    if n2 > 0.25:
        f = 0.5 / math.sqrt(n2)
        bx, by, n2 = bx * f, by * f, 0.25
    bw = math.sqrt(1.0 - n2)
    aw, ax, ay, az = q
    return (aw * bw - ax * bx - ay * by, aw * bx + ax * bw - az * by,
            aw * by + ay * bw + az * bx, az * bw + ax * by - ay * bx)


@njit(cache=True)
def encode(out, mem, inp, tw, dem):
    """The law's command (out, its memory mem, the reference in inp) as the companion's
    SetpointEncoder sends it and the vehicle's Setpoints take it, into dem (N_DEM values,
    NWU/FLU): rates (p, q, r, 0, 0, T) or attitude (q_sp[4], yaw feed-forward, T). Returns
    False for a setpoint the vehicle would refuse (a yaw feed-forward beyond its limit)."""
    t = out[CK.O_U1] / tw[W_TMAX_C]
    t = 0.0 if t < 0.0 else 1.0 if t > 1.0 else t
    lim = tw[W_RATE_LIM]
    if tw[W_MODE] == MODE_RATES:
        for i in range(3):
            v = out[CK.O_P + i]
            dem[i] = -lim if v < -lim else lim if v > lim else v
        dem[3] = 0.0
        dem[4] = 0.0
    else:
        phi = out[CK.O_PHID]
        q = euler_to_quat(phi, out[CK.O_THD], out[CK.O_PSID])
        has = mem[CK.M_HAS_FS] != 0.0  # (desired_euler_rates: the command filter's rates)
        dphi = mem[CK.M_FS + 1] if has else 0.0
        dth = mem[CK.M_FS + 3] if has else 0.0
        q = lead_attitude(q, phi, dphi, dth, tw[W_LEAD_X], tw[W_LEAD_Y])
        yff = inp[CK.I_YAWRD]
        if not abs(yff) <= lim:
            return False
        for i in range(4):
            dem[i] = q[i]
        dem[4] = yff
    dem[5] = t
    return True


# --------------------------------------------------------------------------- the vehicle

@njit(cache=True)
def inner_tick(ps, P, tw, tm, dt):
    """One 250 Hz tick of the bundled vehicle's loops on the demand in tm (InnerLoops.update
    for a RateDemand or an AttitudeDemand): the command into the physics (or the motor lag's
    target)."""
    x = (ps[0], ps[1], ps[2], ps[3], ps[4], ps[5], ps[6], ps[7], ps[8], ps[9], ps[10], ps[11])
    st = tm[M_ST:M_ST + IK.N_ST]
    rate = IK.filter_derivatives(x, dt, tw[W_CUTOFF], st)
    landed = ps[SK.S_LANDED] != 0.0
    integ = tm[M_INT:M_INT + 3]
    if landed:
        for i in range(3):
            integ[i] = 0.0
    d = M_DEM
    if tw[W_MODE] == MODE_RATES:
        rate_sp = (tm[d], tm[d + 1], tm[d + 2])
    else:
        q = euler_to_quat(x[6], x[7], x[8])
        rate_sp = IK.attitude_control(q, (tm[d], tm[d + 1], tm[d + 2], tm[d + 3]), tm[d + 4],
                                      tw[W_AG:W_AG + IK.N_AG])
    ang_acc = (st[IK.ST_ANG_ACC], st[IK.ST_ANG_ACC + 1], st[IK.ST_ANG_ACC + 2])
    frozen = landed or ps[SK.S_SAT] != 0.0
    torque = IK.rate_control(rate, rate_sp, ang_acc, dt, frozen, tw[W_RG:W_RG + 15], integ)
    thrust = tm[M_DEM_T] * tw[W_TMAX_V]
    m0 = torque[0] * tw[W_TN]
    m1 = torque[1] * tw[W_TN + 1]
    m2 = torque[2] * tw[W_TN + 2]
    if not math.isfinite(thrust + m0 + m1 + m2):  # InnerLoops._out's safe fallback
        thrust, m0, m1, m2 = tm[M_LAST_T], 0.0, 0.0, 0.0
    else:
        tm[M_LAST_T] = thrust
    if tw[W_LAG] == 0.0:
        SK.set_command(ps, P, thrust, m0, m1, m2)
        return
    # LaggedPhysics.set_command: the mixed command is the rotors' target, they have not moved
    applied = (ps[SK.S_U], ps[SK.S_U + 1], ps[SK.S_U + 2], ps[SK.S_U + 3], ps[SK.S_U + 4])
    SK.set_command(ps, P, thrust, m0, m1, m2)
    for i in range(5):
        tm[M_LAG_TGT + i] = ps[SK.S_U + i]
        ps[SK.S_U + i] = applied[i]
    if tm[M_LAG_ON] == 0.0:  # a flight started in the air: its rotors were at this command
        tm[M_LAG_ON] = 1.0
        if ps[SK.S_LANDED] == 0.0:
            for i in range(5):
                tm[M_LAG_S + i] = tm[M_LAG_TGT + i]


@njit(cache=True, nogil=True)
def _fly_twin(law, g, mem, P, ps, parts, idx, terms, wparts, widx, wterms, t0_dist, traj, table,
              sig, nst, every, dt, dt_ctrl, delay, n_steps, k_end, run, ring, out, log, tw, tm, pend):
    """engine._fly's flight (measurement delay and noise, reference, law, disturbance, wind,
    physics, log) with the law's command flown through the encoding and the vehicle's loops
    (module docstring). Steps run[R_K] .. k_end; the progress is in run, ps, mem, tm, pend."""
    inp = np.zeros(CK.N_INP)
    d = np.zeros(SK.N_D)
    xo = np.zeros(SK.N_WORK)
    dem = np.zeros(N_DEM)
    has_dist = parts.shape[0] > 0
    has_wind = wparts.shape[0] > 0
    noisy = sig.shape[0] > 0
    k = int(run[E.R_K])
    rows = int(run[E.R_ROWS])
    nz = int(run[E.R_NOISE])
    slots = delay + 1
    inner_every = int(tw[W_INNER_EVERY])
    phase = int(tw[W_PHASE])
    rl_delay = int(tw[W_DELAY])
    n_pend = pend.shape[0]
    while k < k_end:
        if delay > 0:
            for i in range(12):
                ring[k % slots, i] = ps[i]
        if k % every == 0:  # the companion's tick: its setpoint reaches the vehicle now
            t = ps[SK.S_T]
            src = k - delay if k >= delay else 0
            for i in range(12):
                inp[i] = ring[src % slots, i] if delay > 0 else ps[i]
            if noisy:
                for i in range(12):
                    if sig[i] != 0.0:
                        inp[i] = inp[i] + (0.0 + NK.gauss(nst) * sig[i])
                        nz += 1
            reference(traj, table, rows, t, inp)
            code = E._law(law, inp, dt_ctrl, g, mem, out)
            if code >= CK.RAISE_INPUT:
                run[E.R_STOP] = E.STOP_RAISE
                break
            if encode(out, mem, inp, tw, dem):
                if rl_delay == 0:
                    for i in range(N_DEM):
                        tm[M_DEM + i] = dem[i]
                else:  # waits rate_loop_delay_s (sim_bridge.autopilot.setpoints)
                    j = int(run[R_HEAD] + run[R_N]) % n_pend
                    pend[j, 0] = k + rl_delay
                    for i in range(N_DEM):
                        pend[j, 1 + i] = dem[i]
                    run[R_N] += 1
            n = rows
            log[E.L_T, n] = t
            for i in range(12):
                log[E.L_X + i, n] = ps[i]
            for i in range(3):
                log[E.L_REF + i, n] = inp[CK.I_REF + i]
            log[E.L_YAW, n] = inp[CK.I_REF + 9]
            for i in range(4):
                log[E.L_U + i, n] = out[CK.O_U1 + i]
            for i in range(3):
                log[E.L_ATT + i, n] = out[CK.O_PHID + i]
                log[E.L_RATE + i, n] = out[CK.O_P + i]
            for i in range(6):
                log[E.L_C1 + i, n] = out[CK.O_C1 + i]
                log[E.L_RHO + i, n] = out[CK.O_RHO + i]
                log[E.L_BIAS + i, n] = out[CK.O_BIAS + i]
            log[E.L_SAT, n] = out[CK.O_SAT]
            rows += 1
        if (k + phase) % inner_every == 0:  # the vehicle's tick, on its own step count
            while run[R_N] > 0:
                h = int(run[R_HEAD])
                if pend[h, 0] > k:
                    break
                for i in range(N_DEM):
                    tm[M_DEM + i] = pend[h, 1 + i]
                run[R_HEAD] = (h + 1) % n_pend
                run[R_N] -= 1
            inner_tick(ps, P, tw, tm, tw[W_INNER_DT])
        t = ps[SK.S_T]
        if has_dist:
            SK.disturbance3(t, dt, t0_dist, parts, idx, terms, d)
        if has_wind:
            SK.wind3(t, dt, t0_dist, wparts, widx, wterms, d)
        if tw[W_LAG] != 0.0 and ps[SK.S_CRASH] == 0.0:
            motor_lag(ps, tm, tw[W_LAG_A], tw[W_LAG_BETA])
        SK.physics_step(ps, P, d, dt, xo)
        k += 1
        if ps[SK.S_CRASH] != 0.0:
            run[E.R_STOP] = E.STOP_CRASH
            break
    if k >= n_steps and run[E.R_STOP] == 0.0:
        run[E.R_STOP] = E.STOP_DONE
    run[E.R_K] = k
    run[E.R_ROWS] = rows
    run[E.R_NOISE] = nz


@njit(cache=True)
def motor_lag(ps, tm, a, beta):
    """sim_bridge.imperfections.motor_lag on the twin's memory (the same arithmetic)."""
    for i in range(5):
        c = tm[M_LAG_TGT + i]
        s = tm[M_LAG_S + i]
        ps[SK.S_U + i] = c + (s - c) * beta
        tm[M_LAG_S + i] = c + (s - c) * a


# --------------------------------------------------------------------------- the flight

def served_hover(scn, imp: Imperfections) -> float:
    """MPC_THR_HOVER as the bundled vehicle serves it: m g / F_max of the truth, times
    (1 + hover_param_error) (sim_bridge.vehicle_config.initial_param_values)."""
    v = scn.true_vehicle
    return v.mass_kg * v.g_m_s2 / v.thrust_max_n * (1.0 + imp.hover_param_error)


def twin_params(setpoint: str, scn, vehicle: TwinVehicle, dt: float, phase: int = 0) -> np.ndarray:
    """The `tw` array: the companion's encoder and the vehicle's loops for this flight."""
    gn, imp, v, m = vehicle.gains, vehicle.imperfections, scn.true_vehicle, scn.model
    tw = np.zeros(N_TW)
    tw[W_MODE] = MODE_RATES if setpoint == "rates" else MODE_ATTITUDE
    hover = served_hover(scn, imp)
    tw[W_TMAX_C] = m.mass_kg * m.g_m_s2 / hover  # setpoints.setup_loop's ThrustScale
    tw[W_HOVER] = hover
    tw[W_RATE_LIM] = vehicle.rate_limit_rad_s
    tw[W_LEAD_X], tw[W_LEAD_Y] = 1.0 / gn.mc_roll_p, 1.0 / gn.mc_pitch_p  # setpoints.attitude_lead
    every = max(1, round(1.0 / (INNER_RATE_HZ * dt)))
    tw[W_INNER_EVERY] = every
    tw[W_PHASE] = phase % every
    tw[W_INNER_DT] = min(max(every * dt, 1e-4), 0.05)  # InnerLoops.update clamps it so
    tw[W_CUTOFF] = gn.mc_dterm_cutoff
    w2 = v.rotor_speed_max_rad_s ** 2
    tw[W_TMAX_V] = 4.0 * v.kp_n_s2 * w2
    tw[W_TN:W_TN + 3] = (v.kp_n_s2 * v.arm_m * w2, v.kp_n_s2 * v.arm_m * w2, 2.0 * v.cd_nm_s2 * w2)
    tw[W_DELAY] = round(round(imp.rate_loop_delay_s * 1000.0) / 1000.0 / dt)  # Setpoints.delay_s
    if imp.motor_tau_s > 0.0:
        a = math.exp(-dt / imp.motor_tau_s)
        tw[W_LAG], tw[W_LAG_A], tw[W_LAG_BETA] = 1.0, a, imp.motor_tau_s / dt * (1.0 - a)
    tw[W_RG:W_RG + 15] = (gn.mc_rollrate_p, gn.mc_pitchrate_p, gn.mc_yawrate_p,
                          gn.mc_rollrate_i, gn.mc_pitchrate_i, gn.mc_yawrate_i,
                          gn.mc_rollrate_d, gn.mc_pitchrate_d, gn.mc_yawrate_d,
                          gn.mc_rollrate_ff, gn.mc_pitchrate_ff, gn.mc_yawrate_ff,
                          gn.mc_rr_int_lim, gn.mc_pr_int_lim, gn.mc_yr_int_lim)
    yaw_w = gn.mc_yaw_weight if gn.mc_yaw_p > 0.0 else 0.0  # AttitudeControl.set_gains
    tw[W_AG:W_AG + IK.N_AG] = (gn.mc_roll_p, gn.mc_pitch_p, gn.mc_yaw_p, yaw_w,
                               math.radians(gn.mc_rollrate_max), math.radians(gn.mc_pitchrate_max),
                               math.radians(gn.mc_yawrate_max))
    return tw


class TwinFlight(E.Flight):
    """engine.Flight plus the encoder's and the vehicle's arrays."""

    def __init__(self, ctrl, scn, setpoint: str, vehicle: TwinVehicle, *, inner_phase: int = 0, **kw):
        super().__init__(ctrl, scn, **kw)
        self.tw = twin_params(setpoint, scn, vehicle, self.dt, inner_phase)
        self.tm = np.zeros(N_TM)
        # what the vehicle flies until the first setpoint reaches its loops: the companion's
        # neutral setpoint (level at the start's heading, zero rates, the hover thrust), as
        # streamed before offboard
        if setpoint == "rates":
            self.tm[M_DEM:M_DEM + 3] = 0.0
        else:
            self.tm[M_DEM:M_DEM + 4] = IK.q_normalized(euler_to_quat(0.0, 0.0, float(self.ps[8])))
        self.tm[M_DEM_T] = self.tw[W_HOVER]
        run = np.zeros(N_RUN)
        run[:len(self.run)] = self.run
        self.run = run
        rows = int(self.tw[W_DELAY]) // self.every + 2  # demands in flight at once, at most
        self.pend = np.zeros((rows, N_PEND_COLS))

    def advance(self, k_end: int) -> None:
        E.call_compiled(_fly_twin, (self.law, self.g, self.mem, self.P, self.ps, self.parts, self.idx,
                                    self.terms, *self.wind, self.t0_dist, self.traj, self.table, self.sig,
                                    self.nst, self.every, self.dt, self.dt_ctrl, self.delay, self.n_steps,
                                    min(k_end, self.n_steps), self.run, self.ring, self.out, self.log,
                                    self.tw, self.tm, self.pend),
                        "quadlink: the offline twin")


def fly(controller_name: str, scn, *, setpoint: str = "rates", vehicle: TwinVehicle | None = None,
        duration_s: float | None = None, switch: str | None = None, gains_path=None, progress=None,
        controller=None, control_rate_hz: float | None = None, x0=None, trajectory=None,
        disturbance_t0_s: float = 0.0, inner_phase: int = 0) -> SimResult:
    """One flight at rate or attitude setpoints through the bundled vehicle's loops: the
    metrics and log of engine.fly (same arguments), the law's command logged as it gave it.
    `vehicle`: the bundled vehicle's gains, imperfections and rate limit (default: the
    bundled configs/sim.toml). `inner_phase`: the vehicle's step count at the start, modulo
    its 4 physics steps a tick (a replay of a MAVLink flight starts where its vehicle stood)."""
    from quadlink.base.gains import build_controller
    from quadlink.offline.results import finish
    if setpoint not in ("rates", "attitude"):
        check_setpoint(setpoint)
        raise ValueError("the torque path is engine.fly (the law's moments to the mixer)")
    wall0 = time.perf_counter()
    vehicle = vehicle or default_vehicle()
    tm = scn.timing
    duration = tm.duration_s if duration_s is None else float(duration_s)
    if not (duration > 0 and math.isfinite(duration)):
        raise ValueError(f"duration must be a positive number of seconds, not {duration_s!r}")
    ctrl = controller or build_controller(controller_name, scn.model, switch=switch, path=gains_path,
                                         entry=False)
    f = TwinFlight(ctrl, scn, setpoint, vehicle, inner_phase=inner_phase, duration_s=duration,
                   control_rate_hz=control_rate_hz, x0=x0, trajectory=trajectory,
                   disturbance_t0_s=disturbance_t0_s)
    if progress is None:
        f.advance(f.n_steps)
    else:
        per_s = max(1, round(1.0 / f.dt))
        while not f.done:
            f.advance(int(f.run[E.R_K]) + per_s)
            cols = f.columns()
            if cols.shape[1]:
                progress(float(cols[E.L_T, -1]))
    ctrl.sync()
    crash = f.crash()
    res = finish(controller_name, scn, ctrl, f.columns(), f.dt_ctrl, crash[1] if crash else None, wall0)
    res.metrics["setpoint"] = setpoint
    return res


_DEFAULT: list = []


def default_vehicle() -> TwinVehicle:
    """configs/sim.toml as the twin flies it (loaded once)."""
    if not _DEFAULT:
        _DEFAULT.append(load_twin_vehicle())
    return _DEFAULT[0]

