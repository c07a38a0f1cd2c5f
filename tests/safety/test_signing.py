"""MAVLink 2 signing end to end: the real ground-station link and the simulated vehicle over loopback
UDP, attacked by unsigned, wrongly signed, replayed and forged-high-timestamp frames; plus the guard
against pymavlink's stream-timestamp weakness shown on pymavlink's own parser, with and without it."""

from __future__ import annotations

import asyncio
import os
import random

import pytest
from safety_helpers import (
    Pair, arm_command, forged_high_timestamp_frames, mavlink, mavutil, new_key, packer, parse_frames, send_raw,
)

from groundstation.link import signing as gs_signing
from sim_bridge import signing as sim_signing

KEY = bytes(range(32))
SIGN_COUNTERS = ("bad_signature", "replayed", "unsigned_rejected")


# ---- the guard on pymavlink's parser ------------------------------------------------------------
def _receiver(kind: str):
    """A pymavlink connection verifying signatures: stock pymavlink, or with either guard."""
    conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=1, source_component=1)
    counters = dict.fromkeys(SIGN_COUNTERS, 0)
    if kind == "stock":
        conn.setup_signing(KEY, sign_outgoing=True, allow_unsigned_callback=lambda mav, msg_id: False, link_id=0)
    elif kind == "groundstation":
        gs_signing.Signing(conn, KEY, counters, link_id=0)
    else:
        sim_signing.setup(conn, KEY, counters)
    return conn, counters


def _accepted(conn, frame: bytes) -> bool:
    return any(m.get_type() == "COMMAND_LONG" for m in conn.mav.parse_buffer(frame) or [])


@pytest.mark.parametrize("kind", ["stock", "groundstation", "sim_bridge"])
def test_forged_high_timestamp_locks_out_stock_pymavlink_but_not_the_guarded_parsers(kind):
    conn, counters = _receiver(kind)
    genuine = packer(255, 190, KEY, link_id=0)
    try:
        assert _accepted(conn, arm_command().pack(genuine))
        forged = forged_high_timestamp_frames(arm_command(), 255, 190)[0]  # link id 0: the genuine stream
        assert not _accepted(conn, forged)
        locked_out = not _accepted(conn, arm_command().pack(genuine))
        assert locked_out == (kind == "stock")  # stock pymavlink stored the forged timestamp
        if kind != "stock":
            assert counters["bad_signature"] == 1 and counters["replayed"] == 0
    finally:
        conn.close()


@pytest.mark.parametrize("kind", ["groundstation", "sim_bridge"])
def test_guarded_parsers_reject_replays_wrong_keys_and_unsigned_frames_and_count_them(kind):
    conn, counters = _receiver(kind)
    genuine = packer(255, 190, KEY)
    try:
        first = arm_command().pack(genuine)
        assert _accepted(conn, first)
        assert not _accepted(conn, first)  # replayed: same timestamp
        assert _accepted(conn, arm_command().pack(genuine))
        assert not _accepted(conn, arm_command().pack(packer(255, 190, os.urandom(32))))  # wrong key
        assert not _accepted(conn, arm_command().pack(packer(255, 190)))  # unsigned
        assert counters == {"bad_signature": 1, "replayed": 1, "unsigned_rejected": 1}
        # the simulated vehicle, like PX4, takes HEARTBEAT unsigned; the ground station takes nothing unsigned
        hb = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(packer(255, 190))
        took_heartbeat = any(m.get_type() == "HEARTBEAT" for m in conn.mav.parse_buffer(hb) or [])
        assert took_heartbeat == (kind == "sim_bridge")
    finally:
        conn.close()


@pytest.mark.parametrize("kind", ["stock", "groundstation"])
def test_forged_frames_do_not_grow_the_stream_table(kind):
    """Stock pymavlink keeps a timestamp for every (link, sysid, compid) a forged frame names."""
    conn, _ = _receiver(kind)
    rng = random.Random(6)
    try:
        for _ in range(2000):
            mav = packer(rng.randrange(1, 256), rng.randrange(256), os.urandom(32), rng.randrange(256))
            conn.mav.parse_buffer(arm_command().pack(mav))
        streams = len(conn.mav.signing.stream_timestamps)
        assert (streams > 1900) if kind == "stock" else streams == 0
    finally:
        conn.close()


# ---- end to end over UDP ------------------------------------------------------------------------
async def _settle(s: float = 0.3) -> None:
    await asyncio.sleep(s)


async def test_signed_link_connects_arms_and_everything_on_the_wire_is_signed(tmp_path):
    key = new_key(tmp_path)
    async with Pair(tmp_path, key, key) as pair:
        frames: list[bytes] = []
        pair.link.on_frame = frames.append
        await pair.link.connect()
        assert await pair.link.arm() and pair.vehicle.sim.autopilot.armed
        assert await pair.link.disarm()
        await _settle()
        msgs = parse_frames(frames)
        sources = {m.get_srcSystem() for m in msgs}
        assert sources == {1, 255}  # both directions
        assert all(m._header.incompat_flags & mavlink.MAVLINK_IFLAG_SIGNED for m in msgs)
        v, c = pair.vehicle.stats, pair.link.status.counters
        assert v["bad_signature"] == v["replayed"] == v["unsigned_rejected"] == 0
        assert c["bad_signature"] == c["replayed"] == c["unsigned_rejected"] == 0


async def test_signed_vehicle_ignores_an_unsigned_client_and_counts_it(tmp_path):
    key = new_key(tmp_path)
    async with Pair(tmp_path, key, key) as pair:
        await pair.link.connect()
        unsigned = packer(255, 190)
        before = dict(pair.vehicle.stats)
        for _ in range(5):
            send_raw(pair.vehicle_address, arm_command().pack(unsigned),
                     mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, 0.9).pack(unsigned))
        send_raw(pair.vehicle_address, mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(unsigned))
        await _settle()
        v = pair.vehicle.stats
        assert not pair.vehicle.sim.autopilot.armed
        assert v["unsigned_rejected"] - before["unsigned_rejected"] == 10
        assert v["commands_received"] == before["commands_received"]
        assert v["setpoints_received"] == before["setpoints_received"] == 0
        assert v["gcs_heartbeats"] > before["gcs_heartbeats"]  # HEARTBEAT is taken unsigned, like PX4
        assert await pair.link.arm()  # the genuine, signed ground station is obeyed


async def test_signed_vehicle_ignores_a_client_with_the_wrong_key(tmp_path):
    key, other = new_key(tmp_path), new_key(tmp_path, "other.key")
    async with Pair(tmp_path, key, key) as pair:
        await pair.link.connect()
        wrong = packer(255, 190, other.read_bytes())
        for _ in range(5):
            send_raw(pair.vehicle_address, arm_command().pack(wrong))
        await _settle()
        assert not pair.vehicle.sim.autopilot.armed
        assert pair.vehicle.stats["bad_signature"] == 5 and pair.vehicle.stats["commands_received"] == 0


async def test_ground_station_with_the_wrong_key_cannot_connect_and_says_why(tmp_path):
    async with Pair(tmp_path, new_key(tmp_path), new_key(tmp_path, "other.key")) as pair:
        with pytest.raises(TimeoutError, match="same key"):
            await pair.link.connect()
        assert pair.link.status.counters["bad_signature"] > 0 and not pair.link.status.connected
        # and we never talked to a vehicle we could not authenticate (pymavlink would have answered it)
        assert pair.vehicle.stats["datagrams"] == 0


async def test_signed_vehicle_and_ground_station_reject_unsigned_peers(tmp_path):
    async with Pair(tmp_path, new_key(tmp_path), None) as pair:  # the vehicle does not sign
        with pytest.raises(TimeoutError, match="unsigned"):
            await pair.link.connect()
        assert pair.link.status.counters["unsigned_rejected"] > 0


async def test_a_replayed_signed_command_is_rejected(tmp_path):
    key = new_key(tmp_path)
    async with Pair(tmp_path, key, key) as pair:
        sent: list[bytes] = []
        pair.link.on_frame = sent.append
        await pair.link.connect()
        assert await pair.link.arm()
        captured = [f for f in sent for m in parse_frames([f])
                    if m.get_type() == "COMMAND_LONG" and m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM]
        assert await pair.link.disarm() and not pair.vehicle.sim.autopilot.armed
        before = pair.vehicle.stats["commands_received"]
        send_raw(pair.vehicle_address, *captured)  # the attacker replays the recorded arm command
        await _settle()
        assert not pair.vehicle.sim.autopilot.armed
        assert pair.vehicle.stats["replayed"] == len(captured) >= 1
        assert pair.vehicle.stats["commands_received"] == before


@pytest.mark.parametrize("guard", [True, False], ids=["guarded", "stock-pymavlink"])
async def test_forged_high_timestamp_does_not_lock_out_the_ground_station_at_the_vehicle(tmp_path, guard):
    key = new_key(tmp_path)
    async with Pair(tmp_path, key, key) as pair:
        await pair.link.connect()
        if not guard:
            del pair.vehicle._conn.mav.check_signature  # back to pymavlink's own MAVLink.check_signature
        # forged "disarm" frames from the ground station's sysid/compid, every link id, a year ahead
        send_raw(pair.vehicle_address, *forged_high_timestamp_frames(arm_command(arm=False), 255, 190))
        await _settle()
        armed = await pair.link.arm()
        assert armed == guard and pair.vehicle.sim.autopilot.armed == guard
        if guard:
            assert pair.vehicle.stats["bad_signature"] == 256
            assert await pair.link.disarm()


@pytest.mark.parametrize("guard", [True, False], ids=["guarded", "stock-pymavlink"])
async def test_forged_high_timestamp_does_not_lock_out_the_vehicle_at_the_ground_station(tmp_path, guard):
    key = new_key(tmp_path)
    async with Pair(tmp_path, key, key) as pair:
        await pair.link.connect()
        if not guard:
            del pair.link._conn.mav.check_signature
        hb = mavlink.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3)
        send_raw(pair.gs_address, *forged_high_timestamp_frames(hb, 1, 1))  # "the vehicle", a year ahead
        await _settle()
        heartbeats = pair.link.status.counters["heartbeats"]
        assert await pair.link.arm() == guard  # the vehicle's ACK is accepted only with the guard
        await asyncio.sleep(1.2)
        assert (pair.link.status.counters["heartbeats"] > heartbeats) == guard
        if guard:
            assert pair.link.status.counters["bad_signature"] == 256 and pair.link.status.armed


async def test_only_the_configured_vehicle_is_obeyed_and_others_are_counted(tmp_path):
    """Ground station: a second vehicle (sysid 2) on the same port is ignored and counted, and gets
    nothing from us. Vehicle: a command for another system is ignored and counted, signed or not."""
    from safety_helpers import SimVehicle, override

    key = new_key(tmp_path)
    async with Pair(tmp_path, key, key) as pair:
        other = SimVehicle(override(pair.sim_cfg, "mavlink", "sysid", 2))
        other.signing_key = key.read_bytes()
        pair.extra.append(other)
        await other.start()
        await pair.link.connect()
        # an impostor claiming to be sysid 2 says "armed, OFFBOARD" (signed: it holds the key)
        armed_hb = mavlink.MAVLink_heartbeat_message(2, 12, 129, 6 << 16, 4, 3)
        send_raw(pair.gs_address, armed_hb.pack(packer(2, 1, key.read_bytes())))
        await asyncio.sleep(1.2)
        c = pair.link.status.counters
        assert c["foreign"] > 0 and not pair.link.status.armed
        assert pair.link.status.flight_mode != "OFFBOARD"
        assert await pair.link.arm()
        assert pair.vehicle.sim.autopilot.armed and not other.sim.autopilot.armed
        assert other.stats["gcs_heartbeats"] == 0  # we only ever talk to the vehicle we fly
        # at the vehicle: a signed arm for system 2 is not for it
        assert await pair.link.disarm()
        before = pair.vehicle.stats["foreign_sysid_packets"]
        send_raw(pair.vehicle_address, arm_command(target_system=2).pack(packer(255, 190, key.read_bytes(), link_id=7)))
        send_raw(pair.vehicle_address, arm_command(target_system=2).pack(packer(255, 190)))  # unsigned: not even parsed
        await _settle()
        assert not pair.vehicle.sim.autopilot.armed
        assert pair.vehicle.stats["foreign_sysid_packets"] == before + 1
        assert pair.vehicle.stats["unsigned_rejected"] == 1
