"""Configs as `groundstation demo` builds them for a scenario (its [ground_station] tables, the
simulated vehicle's weighed mass), for lockstep flights; what an airframe truly is, to judge what
the ground station identified."""

import math

from groundstation import config
from groundstation.demo import scenario_ground_station, scenario_path
from sim_bridge.dynamics import hover_rotor_speed_rad_s, thrust_coefficient_n_s2
from sim_bridge.flight_controller import true_hover_thrust_norm
from sim_bridge.params import load_config


def scenario_config(scenario: str, airframe: str | None = None) -> config.Config:
    sim = load_config(airframe=airframe)
    cfg = scenario_ground_station(config.load(), scenario_path(scenario))
    return cfg.replace("vehicle", mass_kg=sim.vehicle.mass_kg, inertia_kg_m2=list(sim.vehicle.inertia_kg_m2))


def true_values(sim) -> dict:
    """What the airframe truly is, as the ground station would identify it: its hover setpoint, the
    slope of its collective thrust (m/s² per unit of setpoint) there, its rotor drag at hover."""
    v, k = sim.vehicle, sim.px4.THR_MDL_FAC
    hover = true_hover_thrust_norm(sim)

    def accel(u: float) -> float:  # the firmware's THR_MDL_FAC inverse, then the ESC and ω²
        s = u if k <= 0 else (-(1 - k) + math.sqrt((1 - k) ** 2 + 4 * k * u)) / (2 * k)
        omega = v.rotor_idle_speed_rad_s + s * (v.rotor_max_speed_rad_s - v.rotor_idle_speed_rad_s)
        return 4 * thrust_coefficient_n_s2(v) * omega * omega / v.mass_kg

    gain = (accel(hover + 1e-4) - accel(hover - 1e-4)) / 2e-4
    drag = 4 * v.rotor_drag_n_per_rad_s_m_s * hover_rotor_speed_rad_s(v)
    return {"hover": hover, "gain": gain, "drag_xy": drag, "mass": v.mass_kg}
