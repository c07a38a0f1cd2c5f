"""A MAVSDK-only client (mavsdk 4.x `mavsdk.asyncio`; nothing from this project): connect to a PX4
(the simulated vehicle in the tests), arm, fly a short OFFBOARD attitude-rate climb, read telemetry,
land, disarm. Prints one JSON object with what it saw; exits 0 when every step succeeded.

    python tests/peers/mavsdk_offboard_flight.py udpin://127.0.0.1:14540

PX4 wants the setpoint stream running before OFFBOARD is accepted: this client keeps calling
set_attitude_rate() at 20 Hz itself (MAVSDK repeats the last setpoint too, but its repeat stops as
long as the vehicle's heartbeat does not show OFFBOARD yet).
"""

import asyncio
import json
import sys
import time

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import AttitudeRate, OffboardAsync, OffboardError
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync


async def first(stream, predicate=lambda v: True, timeout_s=10.0):
    """The first value of a telemetry stream that satisfies predicate."""
    async def take():
        async for value in stream:
            if predicate(value):
                return value
    return await asyncio.wait_for(take(), timeout_s)


async def main(url: str) -> int:
    seen = {}
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(url)
        system = await mavsdk.first_autopilot(timeout_s=10.0)
        if system is None:
            print(json.dumps({"error": "no autopilot"}))
            return 1
        telemetry, action, offboard = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        seen["armed_at_start"] = await first(telemetry.subscribe_armed())
        seen["mode_at_start"] = (await first(telemetry.subscribe_flight_mode())).name
        seen["landed_at_start"] = (await first(telemetry.subscribe_landed_state(),
                                               lambda s: s != LandedState.UNKNOWN)).name

        setpoint = AttitudeRate(0.0, 0.0, 0.0, 0.0)

        async def stream():
            while True:
                await offboard.set_attitude_rate(setpoint)
                await asyncio.sleep(0.05)

        streamer = asyncio.create_task(stream())
        try:
            deadline = time.monotonic() + 10.0
            while True:  # the vehicle refuses OFFBOARD until the stream has run for a while
                await asyncio.sleep(0.5)
                try:
                    await offboard.start()
                    break
                except OffboardError as exc:
                    if time.monotonic() > deadline:
                        raise
                    seen.setdefault("offboard_refusals", []).append(exc.result.name)
            await action.arm()
            seen["mode_offboard"] = (await first(telemetry.subscribe_flight_mode(),
                                                 lambda m: m == FlightMode.OFFBOARD)).name
            setpoint = AttitudeRate(0.0, 0.0, 0.0, 0.62)  # climb
            seen["in_air"] = await first(telemetry.subscribe_in_air(), bool)
            climbed = await first(telemetry.subscribe_position_velocity_ned(), lambda pv: pv.position.down_m < -0.5)
            seen["climbed_down_m"] = round(climbed.position.down_m, 3)
            setpoint = AttitudeRate(0.0, 0.0, 0.0, 0.5)  # about hover
            euler = await first(telemetry.subscribe_attitude_euler())
            seen["attitude_euler_deg"] = [round(euler.roll_deg, 2), round(euler.pitch_deg, 2), round(euler.yaw_deg, 2)]
            await action.land()
            seen["mode_landing"] = (await first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.LAND)).name
            seen["landed_state_landing"] = (await first(telemetry.subscribe_landed_state(),
                                                        lambda s: s == LandedState.LANDING)).name
            seen["landed"] = (await first(telemetry.subscribe_landed_state(),
                                          lambda s: s == LandedState.ON_GROUND, timeout_s=20.0)).name
        finally:
            streamer.cancel()
        await action.disarm()
        seen["armed_at_end"] = await first(telemetry.subscribe_armed(), lambda a: not a)
        final = await first(telemetry.subscribe_position_velocity_ned())
        seen["final_down_m"] = round(final.position.down_m, 3)
    print(json.dumps(seen))
    return 0


if __name__ == "__main__":
    sys.exit(asyncio.run(main(sys.argv[1] if len(sys.argv) > 1 else "udpin://0.0.0.0:14540")))
