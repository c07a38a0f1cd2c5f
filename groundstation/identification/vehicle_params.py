"""What a PX4 vehicle tells about itself, read at connect: the parameters that shape what the ground
station assumes (hover thrust, thrust curve, mass on PX4's SIH, yaw moment, rate gains).

Each is read concurrently with the link's PARAM_REQUEST_READ (retries and timeout included), so
a vehicle that lacks some (SIH_MASS exists only on PX4's SIH) costs one timeout, not one per name.
"""

from __future__ import annotations

import asyncio

NAMES = ("MPC_THR_HOVER", "THR_MDL_FAC", "SIH_MASS", "CA_ROTOR0_KM",
         "MC_ROLLRATE_P", "MC_PITCHRATE_P", "MC_YAWRATE_P", "MC_YAWRATE_I")


async def read(link, names=NAMES) -> dict[str, float | None]:
    """name -> value as the vehicle has it, None where it has no such parameter (or did not answer)."""
    values = await asyncio.gather(*(link.read_param(name) for name in names))
    return dict(zip(names, values))


def summary(values: dict[str, float | None]) -> str:
    known = [f"{k} {v:g}" for k, v in values.items() if v is not None]
    missing = [k for k, v in values.items() if v is None]
    line = "vehicle parameters: " + (", ".join(known) or "none answered")
    return line + (f" (not on this vehicle: {', '.join(missing)})" if missing else "")


def adoption(params: dict[str, float | None], cfg) -> tuple[list[tuple[str, tuple]], list[str]]:
    """What the ground station takes of what the vehicle told: the loop calls (method, arguments
    after now_s) and the lines for the event log. Its hover thrust and thrust curve; its mass only
    where it knows it (PX4 SIH) and the user has not written one ("the mass is the user's")."""
    calls, lines = [], []
    hover, factor, sih_mass = params.get("MPC_THR_HOVER"), params.get("THR_MDL_FAC"), params.get("SIH_MASS")
    if hover is not None and 0.05 < hover < 0.95:
        calls.append(("set_hover_thrust", (hover, "MPC_THR_HOVER from the vehicle")))
    else:
        lines.append(f"MPC_THR_HOVER not available, using config hover thrust {cfg.vehicle.hover_thrust:.3f}")
    if factor is not None and 0.0 <= factor <= 1.0:
        calls.append(("set_thrust_model", (factor, "THR_MDL_FAC from the vehicle")))
    origin, user_mass = cfg.origin("vehicle.mass_kg"), cfg.user_set("vehicle.mass_kg")
    if not user_mass and sih_mass is not None and sih_mass > 0.0:
        calls.append(("set_mass", (sih_mass, "SIH_MASS from the vehicle")))
    elif user_mass:
        lines.append(f"mass {cfg.vehicle.mass_kg:.3f} kg (from {origin})")
    else:
        lines.append(f"mass {cfg.vehicle.mass_kg:.3f} kg from {origin}: the vehicle does not tell its mass; "
                     "weigh it and set [vehicle] mass_kg, or the hand feels M and D scaled by the error")
    return calls, lines
