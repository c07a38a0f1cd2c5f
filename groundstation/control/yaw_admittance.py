"""Yaw by hand: a twist about the vertical turns the vehicle like an inertia J_ψ with damping D_ψ,
J_ψ ψ̈_r + D_ψ ψ̇_r = τ̂_z, switched in and out by its own threshold and dwell (the force's rule,
on |τ̂_z|), and holds the new heading when let go (the yaw reference's rate decays through D_ψ).

τ̂_z is the estimator's external torque about body z (FRD, N·m; near hover the world's down axis,
so positive turns the heading clockwise seen from above, as NED yaw does). On an onboard rate loop
with integral action (PX4's MC_YAWRATE_I) a steady twist is taken up by that integrator within a
few seconds and τ̂_z fades with it: the hand then feels the vehicle grow stiff again.
"""

from __future__ import annotations

import math

from groundstation.config import SwitchingConfig, YawConfig
from groundstation.control.switching import SwitchingRule

STOPPED_RAD_S = 0.005


class YawAdmittance:
    def __init__(self, cfg: YawConfig):
        self.cfg = cfg
        self.rule = SwitchingRule(SwitchingConfig(threshold_n=cfg.threshold_nm, dwell_s=cfg.dwell_s))
        self.rate_rad_s = 0.0

    @property
    def interacting(self) -> bool:
        return self.rule.interacting

    def reset(self) -> None:
        self.rule.reset()
        self.rate_rad_s = 0.0

    def update(self, t_s: float, dt_s: float, torque_z_frd_nm: float, yaw_rad: float) -> float:
        """The yaw reference after dt_s (rad, wrapped to ±π); its rate is `rate_rad_s`."""
        cfg = self.cfg
        push = torque_z_frd_nm if self.rule.update(t_s, abs(torque_z_frd_nm)) else 0.0
        self.rate_rad_s += dt_s * (push - cfg.damping_nms_per_rad * self.rate_rad_s) / cfg.inertia_kg_m2
        if not self.rule.interacting and abs(self.rate_rad_s) < STOPPED_RAD_S:
            self.rate_rad_s = 0.0
        return math.remainder(yaw_rad + self.rate_rad_s * dt_s, math.tau)
