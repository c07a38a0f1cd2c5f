"""The per-tick MAVLink encoders of the ground-station link (link.mavlink.FrameEncoder) against
pymavlink's own `*_send`: the same bytes, frame for frame, unsigned and signed (same sequence
numbers, signing timestamps, counters), and the same frames in the .tlog callback; and the
HIGHRES_IMU decoder (link.mavlink.highres_imu_fields) against pymavlink's parser."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from procs import free_udp_port
from safety_helpers import new_key, packer, send_raw

import asyncio

from groundstation import config as gs_config
from groundstation.link import mavlink as gs_mavlink
from groundstation.types import Command, Pose

mavlink = gs_mavlink.mavlink


class Capture:
    """Stands in for the connection's file: collects what is written."""

    def __init__(self):
        self.frames: list[bytes] = []

    def write(self, buf) -> None:
        self.frames.append(bytes(buf))


def _link(tmp_path, signed: bool) -> gs_mavlink.MavlinkLink:
    cfg = gs_config.load(overrides=["link.url=udpout:127.0.0.1:9"])  # discard port: nothing listens
    if signed:
        cfg = cfg.replace("link", signing_key_file=str(new_key(tmp_path)))
    return gs_mavlink.MavlinkLink(cfg)


def _reference(link: gs_mavlink.MavlinkLink, capture: Capture):
    """A stock pymavlink MAVLink object in the same state as the link's (seq, signing)."""
    mine = link._conn.mav
    ref = mavlink.MAVLink(capture, srcSystem=mine.srcSystem, srcComponent=mine.srcComponent)
    ref.seq = mine.seq
    if mine.signing.sign_outgoing:
        ref.signing.secret_key = mine.signing.secret_key
        ref.signing.link_id = mine.signing.link_id
        ref.signing.timestamp = mine.signing.timestamp
        ref.signing.sign_outgoing = True
    return ref


@pytest.mark.parametrize("signed", [False, True])
def test_setpoint_and_odometry_frames_are_pymavlinks(tmp_path, monkeypatch, signed):
    assert gs_mavlink.FAST_ENCODING
    link = _link(tmp_path, signed)
    try:
        sent, logged, expected = Capture(), [], Capture()
        monkeypatch.setattr(link._conn, "write", sent.write)
        link.on_frame = logged.append
        ref = _reference(link, expected)
        assert ref.signing.sign_outgoing == signed
        monkeypatch.setattr(link, "_boot_ms", lambda: 123456)
        rng = random.Random(1)
        for i in range(300):  # through a seq wrap-around
            rates = np.array([rng.uniform(-3, 3), rng.choice([0.0, -0.0, rng.uniform(-3, 3)]), rng.uniform(-1, 1)])
            thrust = rng.choice([0.0, 1.0, rng.random()])
            pos = np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), rng.choice([0.0, rng.uniform(-3, 0)])])
            q = np.array([rng.uniform(-1, 1) for _ in range(4)])
            pose = Pose(i * 0.01, pos, q / np.linalg.norm(q))
            if i % 2:  # the runtime's tick: both in one datagram
                assert link.send(Command(i * 0.01, thrust, rates), pose)
            else:
                assert link.send(Command(i * 0.01, thrust, rates))
                link.send_pose(pose)
            ref.set_attitude_target_send(123456, *link.target, gs_mavlink.IGNORE_ATTITUDE, [1.0, 0.0, 0.0, 0.0],
                                         *rates.tolist(), thrust)
            nan = math.nan
            ref.odometry_send(int(i * 0.01 * 1e6), mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD,
                              *pos.tolist(), (q / np.linalg.norm(q)).tolist(), nan, nan, nan, nan, nan, nan,
                              link._odo_cov, [nan] * 21, 0, mavlink.MAV_ESTIMATOR_TYPE_VISION, 100)
        assert b"".join(sent.frames) == b"".join(expected.frames)
        assert sent.frames[2] == expected.frames[2] + expected.frames[3]  # one write for the pair
        assert len(sent.frames) == 150 * 2 + 150
        assert logged == expected.frames  # the .tlog sees exactly what went out, frame by frame
        mine = link._conn.mav
        assert (mine.seq, mine.total_packets_sent, mine.total_bytes_sent) == \
               (ref.seq, ref.total_packets_sent, ref.total_bytes_sent)
        assert mine.signing.timestamp == ref.signing.timestamp
        if signed:
            assert all(f[2] & mavlink.MAVLINK_IFLAG_SIGNED for f in expected.frames)
        # and pymavlink's parser reads a merged datagram back as the two messages sent
        parser = mavlink.MAVLink(Capture())
        msgs = parser.parse_buffer(sent.frames[2]) or []
        assert [m.get_type() for m in msgs] == ["SET_ATTITUDE_TARGET", "ODOMETRY"]
        c = link.status.counters
        assert c["setpoints_sent"] == 300 and c["odometry_sent"] == 300
    finally:
        link.close()


def test_rejected_setpoints_send_nothing(tmp_path, monkeypatch):
    link = _link(tmp_path, False)
    try:
        sent = Capture()
        monkeypatch.setattr(link._conn, "write", sent.write)
        for thrust, rates in ((math.nan, (0, 0, 0)), (1.01, (0, 0, 0)), (-0.01, (0, 0, 0)),
                              (0.5, (math.inf, 0, 0)), (0.5, (0, math.nan, 0)), (0.5, (0, 0, -math.inf))):
            assert not link.send(Command(0.0, thrust, np.array(rates, float)))
        assert sent.frames == [] and link.status.counters["rejected_setpoints"] == 6
        # a refused setpoint does not hold back the pose that came with it
        assert not link.send(Command(0.0, math.nan, np.zeros(3)), Pose(0.0, np.zeros(3), np.array([1.0, 0, 0, 0])))
        assert [f[7] | f[8] << 8 for f in sent.frames] == [mavlink.MAVLINK_MSG_ID_ODOMETRY]
    finally:
        link.close()


def _imu_message(rng: random.Random) -> "mavlink.MAVLink_highres_imu_message":
    floats = [rng.choice([0.0, -0.0, math.nan, math.inf] + [rng.uniform(-20, 20)] * 4) for _ in range(13)]
    tail = rng.choice([[0, 0], [rng.randrange(65536), 0], [rng.randrange(65536), rng.randrange(256)]])
    if rng.random() < 0.3:
        floats[3:] = [0.0] * 10  # long runs of trailing zeros: the most truncated payloads
        tail = [0, 0]
    return mavlink.MAVLink_highres_imu_message(rng.randrange(2**64), *floats, *tail)


def _same(a, b) -> bool:
    return all(x == y or (isinstance(x, float) and math.isnan(x) and math.isnan(y)) for x, y in zip(a, b))


def test_highres_imu_decoder_reads_what_pymavlink_reads_and_declines_the_rest(tmp_path):
    rng = random.Random(2)
    tx = packer(1, 1)
    signed_tx = packer(1, 1, key=bytes(range(32)))
    for i in range(600):  # through seq wrap-arounds
        msg = _imu_message(rng)
        frame = bytes(msg.pack(tx))
        parser = mavlink.MAVLink(None)
        ref = parser.parse_buffer(frame)[0]
        got = gs_mavlink.highres_imu_fields(frame)
        assert got is not None
        seq, sysid, compid, values = got
        assert (seq, sysid, compid) == (ref.get_seq(), 1, 1)
        assert _same(values, [getattr(ref, name) for name in ref.fieldnames])
        # declined: a corrupted byte (pymavlink's CRC check fails it too), cut short, two frames in
        # one datagram, a signed frame, another message
        k = rng.randrange(1, len(frame))
        broken = frame[:k] + bytes([frame[k] ^ (1 << rng.randrange(8))]) + frame[k + 1:]
        if broken[1] == frame[1] and broken[7] == frame[7]:
            assert gs_mavlink.highres_imu_fields(broken) is None
            strict = mavlink.MAVLink(None)
            strict.robust_parsing = True
            assert not any(m.get_type() == "HIGHRES_IMU" for m in strict.parse_buffer(broken) or [])
        assert gs_mavlink.highres_imu_fields(frame[:-1]) is None
        assert gs_mavlink.highres_imu_fields(frame + frame) is None
        assert gs_mavlink.highres_imu_fields(bytes(msg.pack(signed_tx))) is None
    heartbeat = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(tx)
    assert gs_mavlink.highres_imu_fields(bytes(heartbeat)) is None


async def test_the_fast_and_the_general_path_give_the_same_samples_and_counts():
    """The same HIGHRES_IMU datagrams, over UDP, to a link on the fast path and to one with it
    turned off (pymavlink's parser then reads every frame)."""
    links, samples, tlogs, observed = [], [[], []], [[], []], []
    for k in range(2):
        link = gs_mavlink.MavlinkLink(gs_config.load(), f"udpin:127.0.0.1:{free_udp_port()}")
        link.on_imu = samples[k].append
        link.on_frame = tlogs[k].append
        links.append(link)
    links[0].on_message = lambda msg: observed.append(msg.get_type())
    links[1]._port._fast_imu = lambda data: False
    opened = [asyncio.create_task(link.connect()) for link in links]
    await asyncio.sleep(0.05)
    rng, tx, stranger = random.Random(3), packer(1, 1), packer(9, 1)
    frames = [bytes(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(tx))]
    for i in range(40):
        tx.seq = (tx.seq + rng.choice([0, 0, 0, 2])) % 256  # some frames lost
        frames.append(bytes(_imu_message(rng).pack(tx)))
        if i % 10 == 0:
            frames.append(bytes(_imu_message(rng).pack(stranger)))  # another vehicle's
    for frame in frames:
        for link in links:
            send_raw(("127.0.0.1", link._port.conn.port.getsockname()[1]), frame)
        await asyncio.sleep(0.002)
    await asyncio.wait_for(asyncio.gather(*opened), 1.0)
    await asyncio.sleep(0.1)
    for link in links:
        link.close()
    assert len(samples[0]) == len(samples[1]) > 10  # the non-finite ones are counted, not fused
    for a, b in zip(*samples):
        np.testing.assert_array_equal(a.specific_force_frd_m_s2, b.specific_force_frd_m_s2)
    received = [[f for f in tlog if f[5] != gs_config.load().link.gcs_sysid] for tlog in tlogs]  # not our own
    assert received[0] == received[1] and len(received[0]) > 20
    fast, general = (link.status.counters for link in links)
    for key in ("rx", "foreign", "bad_imu", "bad_data", "rejected_datagrams"):
        assert fast.get(key) == general.get(key), key
    assert fast["rejected_datagrams"] == 4  # the stranger's
    assert links[0].packet_loss_percent == links[1].packet_loss_percent > 0.0
    # pymavlink's parser saw the first link's heartbeat and the stranger's frames, not its IMU
    assert links[0]._conn.mav.total_packets_received == 1 + 4
    assert links[1]._conn.mav.total_packets_received == len(frames)
    assert "HEARTBEAT" in observed and "HIGHRES_IMU" not in observed  # observers: all but the IMU
