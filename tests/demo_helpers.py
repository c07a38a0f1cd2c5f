"""Configs as `groundstation demo` builds them for a scenario (its [ground_station] tables, the
simulated vehicle's weighed mass), for lockstep flights."""

from groundstation import config
from groundstation.demo import scenario_ground_station, scenario_path
from sim_bridge.params import load_config


def scenario_config(scenario: str, airframe: str | None = None) -> config.Config:
    sim = load_config(airframe=airframe)
    cfg = scenario_ground_station(config.load(), scenario_path(scenario))
    return cfg.replace("vehicle", mass_kg=sim.vehicle.mass_kg, inertia_kg_m2=list(sim.vehicle.inertia_kg_m2))
