"""The per-tick MAVLink encoders of the ground-station link (link.mavlink.FrameEncoder) against
pymavlink's own `*_send`: the same bytes, frame for frame, unsigned and signed (same sequence
numbers, signing timestamps, counters), and the same frames in the .tlog callback."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from safety_helpers import new_key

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
            assert link.send(Command(i * 0.01, thrust, rates))
            ref.set_attitude_target_send(123456, *link.target, gs_mavlink.IGNORE_ATTITUDE, [1.0, 0.0, 0.0, 0.0],
                                         *rates.tolist(), thrust)
            pos = np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), rng.choice([0.0, rng.uniform(-3, 0)])])
            q = np.array([rng.uniform(-1, 1) for _ in range(4)])
            link.send_pose(Pose(i * 0.01, pos, q / np.linalg.norm(q)))
            nan = math.nan
            ref.odometry_send(int(i * 0.01 * 1e6), mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD,
                              *pos.tolist(), (q / np.linalg.norm(q)).tolist(), nan, nan, nan, nan, nan, nan,
                              link._odo_cov, [nan] * 21, 0, mavlink.MAV_ESTIMATOR_TYPE_VISION, 100)
        assert sent.frames == expected.frames
        assert logged == expected.frames  # the .tlog sees exactly what went out
        mine = link._conn.mav
        assert (mine.seq, mine.total_packets_sent, mine.total_bytes_sent) == \
               (ref.seq, ref.total_packets_sent, ref.total_bytes_sent)
        assert mine.signing.timestamp == ref.signing.timestamp
        if signed:
            assert all(f[2] & mavlink.MAVLINK_IFLAG_SIGNED for f in sent.frames)
        # and pymavlink's parser reads them back as the messages sent
        parser = mavlink.MAVLink(Capture())
        msgs = parser.parse_buffer(b"".join(sent.frames[:2])) or []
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
    finally:
        link.close()
