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
