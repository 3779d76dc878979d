"""What the controller is fed: the vehicle's state from telemetry, and the reference it tracks.

The newest ATTITUDE (FRD body rates) and LOCAL_POSITION_NED become a `State` in NWU with
Euler-angle rates, through quadlink.base.frames only. The reference is the trajectory anchored
where the vehicle was when offboard started (quadlink.base.trajectories.anchored).
"""
from __future__ import annotations

from controllers.types import Reference, State

from quadlink.base import frames
from quadlink.base.trajectories import anchored


class StateBuilder:
    """ATTITUDE + LOCAL_POSITION_NED -> controllers.types.State (NWU, Euler-angle rates).

    Yaw is unwrapped so it stays continuous across +-pi, as an integrated yaw is in the
    offline simulation."""

    def __init__(self):
        self._psi = None

    def reset(self) -> None:
        self._psi = None

    def build(self, att, pos) -> State:
        euler = frames.euler_ned_to_nwu((att.roll, att.pitch, att.yaw))
        rate_flu = frames.frd_to_flu((att.rollspeed, att.pitchspeed, att.yawspeed))
        euler_rate = frames.body_rates_to_euler_rates(euler, rate_flu)
        psi = euler[2]
        if self._psi is not None:
            psi = self._psi + frames.wrap_pi(psi - self._psi)
        self._psi = psi
        return State(frames.ned_to_nwu((pos.x, pos.y, pos.z)),
                     frames.ned_to_nwu((pos.vx, pos.vy, pos.vz)),
                     (euler[0], euler[1], psi), euler_rate)


def state_from_telemetry(att, pos) -> State:
    return StateBuilder().build(att, pos)


class ReferenceClock:
    """The anchored trajectory in trajectory time tau = now - t0; after `freeze(now)` it holds
    the point reached then, with zero derivatives (a hold setpoint for the controller)."""

    def __init__(self, trajectory, t0_s: float, origin_w_m, yaw0_rad: float):
        self.traj = anchored(trajectory, origin_w_m, yaw0_rad)
        self.t0 = t0_s
        self._frozen: Reference | None = None
        self.frozen_tau = None

    @property
    def frozen(self) -> bool:
        return self._frozen is not None

    def tau(self, now: float) -> float:
        return now - self.t0

    def freeze(self, now: float) -> None:
        if self._frozen is None:
            tau = self.tau(now)
            r = self.traj.sample(tau)
            self._frozen = Reference(r.pos_w_m, yaw_rad=r.yaw_rad)
            self.frozen_tau = tau

    def sample(self, now: float) -> Reference:
        if self._frozen is not None:
            return self._frozen
        return self.traj.sample(self.tau(now))
