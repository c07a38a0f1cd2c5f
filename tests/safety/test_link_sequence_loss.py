"""The link's packet loss: the gaps in its own vehicle's sequence numbers, over real UDP."""

import asyncio

from groundstation import config as gs_config
from groundstation.link.mavlink import MavlinkLink
from procs import free_udp_port
from safety_helpers import mavlink, packer, send_raw


def _heartbeat(mav, seq: int) -> bytes:
    mav.seq = seq
    return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0,
                                             mavlink.MAV_STATE_STANDBY, 3).pack(mav)


async def test_sequence_gaps_of_the_vehicle_are_its_loss_and_other_senders_do_not_count():
    port = free_udp_port()
    link = MavlinkLink(gs_config.load(), f"udpin:127.0.0.1:{port}")
    vehicle, stranger = packer(1, 1), packer(7, 1)
    connected = asyncio.create_task(link.connect())  # opens the port, then waits for a heartbeat
    await asyncio.sleep(0.05)
    address = ("127.0.0.1", port)
    # seq 0 1 2, then 5 (3 and 4 lost), 6, and across the wrap 254 → 1 (255 and 0 lost)
    for seq in (0, 1, 2, 5, 6, 254, 1):
        send_raw(address, _heartbeat(vehicle, seq))
        send_raw(address, _heartbeat(stranger, (100 + 3 * seq) % 256))  # every frame a gap: not ours
        await asyncio.sleep(0.01)
    await asyncio.wait_for(connected, 1.0)
    await asyncio.sleep(0.1)
    link.close()
    assert link.status.counters["heartbeats"] == 7
    assert link.status.counters["foreign"] == 7
    # 5 → 6 is no gap; 6 → 254 loses 247; 254 → 1 loses 2: (2 + 247 + 2) lost of 7 + 251
    assert link.packet_loss_percent == 100.0 * 251 / (7 + 251)
