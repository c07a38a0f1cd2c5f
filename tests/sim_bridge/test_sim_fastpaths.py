"""The per-step shortcuts agree with what they replace: MAVLink framing (pymavlink), quaternions
(scipy), the mocap noise stream (numpy's normal), and the cost they were made for."""

from __future__ import annotations

import os
import random
import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

os.environ["MAVLINK20"] = "1"  # before pymavlink's mavutil is imported
from pymavlink import mavutil  # noqa: E402

from sim_bridge.dynamics import quat_wxyz_from_matrix  # noqa: E402
from sim_bridge.mavfast import FastDecoder, FastEncoder  # noqa: E402
from sim_bridge.mocap import MocapModel  # noqa: E402
from sim_bridge.params import SimConfig  # noqa: E402
from sim_bridge.simulation import Simulation  # noqa: E402

mavlink = mavutil.mavlink


def _f() -> float:
    return random.choice([0.0, random.uniform(-5.0, 5.0), random.uniform(-1e-3, 1e-3)])


STREAMED = {
    # pymavlink *_encode arguments in declaration order -> the same values in wire order
    "heartbeat": (lambda: (random.randint(0, 40), 12, random.randint(0, 255), random.randint(0, 2**32 - 1), random.randint(0, 8), 3),
                  lambda a: (a[3], a[0], a[1], a[2], a[4], a[5])),
    "attitude": (lambda: (random.randint(0, 2**32 - 1), *[_f() for _ in range(6)]), lambda a: a),
    "attitude_quaternion": (lambda: (random.randint(0, 2**32 - 1), *[_f() for _ in range(7)]), lambda a: (*a, 0.0, 0.0, 0.0, 0.0)),
    "local_position_ned": (lambda: (random.randint(0, 2**32 - 1), *[_f() for _ in range(6)]), lambda a: a),
    "extended_sys_state": (lambda: (0, random.randint(0, 4)), lambda a: a),
    "sys_status": (lambda: (7, 7, 3, 250, 16200, -1, random.choice([-1, 0, 100]), 0, 0, 0, 0, 0, 0),
                   lambda a: (*a[:6], *a[7:], a[6], 0, 0, 0)),
    "highres_imu": (lambda: (random.randint(0, 2**63), *[_f() for _ in range(13)], 0x3F, 0), lambda a: a),
}


@pytest.mark.parametrize("name", sorted(STREAMED))
def test_fast_encoder_frames_byte_for_byte_as_pymavlink(name: str) -> None:
    make, wire = STREAMED[name]
    cls = getattr(mavlink, f"MAVLink_{name}_message")
    encoder = FastEncoder(cls)
    mav = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
    for i in range(300):
        args = make()
        mav.seq = i % 256
        expected = bytes(getattr(mav, f"{name}_encode")(*args).pack(mav))
        assert encoder.pack(mav, *wire(args)) == expected, args


def _parse(data: bytes):
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    return parser.parse_buffer(data)


def test_fast_decoder_reads_setpoints_and_odometry_as_pymavlink() -> None:
    decoder = FastDecoder([mavlink.MAVLink_set_attitude_target_message, mavlink.MAVLink_odometry_message])
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    nan = float("nan")
    for i in range(200):
        q = [1.0, 0.0, 0.0, 0.0] if i % 2 else [_f() for _ in range(4)]
        rates = [_f() for _ in range(3)]
        msg = gcs.set_attitude_target_encode(i, random.randint(0, 3), random.randint(0, 1), random.choice([0, 7, 128, 135]), q, *rates, _f())
        data = bytes(msg.pack(gcs))
        [(msg_id, sysid, compid, v)] = decoder.decode(data)
        ref = _parse(data)[0]
        assert (msg_id, sysid, compid) == (82, 255, 190)
        assert (v[9], v[10], v[11], v[5], v[6], v[7], v[8]) == (
            ref.target_system, ref.target_component, ref.type_mask, ref.body_roll_rate, ref.body_pitch_rate, ref.body_yaw_rate, ref.thrust)
        odo = gcs.odometry_encode(i, 1, 8, _f(), _f(), _f(), [_f() for _ in range(4)], nan, nan, nan, _f(), _f(), _f(),
                                  [0.0] * 21, [nan] * 21, 0, random.choice([0, 6]), 100)
        data = bytes(odo.pack(gcs))
        [(msg_id, _, _, v)] = decoder.decode(data)
        ref = _parse(data)[0]
        assert msg_id == 331 and (v[56], (v[1], v[2], v[3]), list(v[4:8]), v[59]) == (
            ref.frame_id, (ref.x, ref.y, ref.z), ref.q, ref.estimator_type)


def test_fast_decoder_leaves_everything_else_to_pymavlink() -> None:
    decoder = FastDecoder([mavlink.MAVLink_set_attitude_target_message])
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    frame = bytes(gcs.set_attitude_target_encode(1, 1, 1, 128, [1, 0, 0, 0], 0.1, 0.0, 0.0, 0.5).pack(gcs))
    assert decoder.decode(frame) is not None
    bad_crc = frame[:-1] + bytes([frame[-1] ^ 1])
    signed = bytes([frame[0], frame[1], 0x01]) + frame[3:] + bytes(13)
    heartbeat = bytes(gcs.heartbeat_encode(6, 8, 0, 0, 0).pack(gcs))
    for data in (bad_crc, frame[:-1], signed, heartbeat, b"", b"\xfe\x09" + frame[2:],
                 frame + heartbeat, heartbeat + frame, frame + bad_crc, frame + frame[:-1], frame + b"\0"):
        assert decoder.decode(data) is None


def test_fast_decoder_reads_every_frame_of_a_datagram_as_pymavlink() -> None:
    """A tick's setpoint and ODOMETRY in one datagram (the ground station's pymavlink link)."""
    decoder = FastDecoder([mavlink.MAVLink_set_attitude_target_message, mavlink.MAVLink_odometry_message])
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    nan = float("nan")
    setpoint = bytes(gcs.set_attitude_target_encode(7, 1, 1, 128, [1, 0, 0, 0], 0.1, -0.2, 0.3, 0.5).pack(gcs))
    odometry = bytes(gcs.odometry_encode(8, 1, 8, 0.5, -1.0, -2.0, [1, 0, 0, 0], nan, nan, nan, nan, nan, nan,
                                         [0.0] * 21, [nan] * 21, 0, 6, 100).pack(gcs))
    frames = decoder.decode(setpoint + odometry)
    refs = _parse(setpoint + odometry)
    assert [f[0] for f in frames] == [82, 331] and [r.get_msgId() for r in refs] == [82, 331]
    assert (frames[0][3][5], frames[0][3][6], frames[0][3][7], frames[0][3][8]) == (
        refs[0].body_roll_rate, refs[0].body_pitch_rate, refs[0].body_yaw_rate, refs[0].thrust)
    assert (frames[1][3][1], frames[1][3][2], frames[1][3][3]) == (refs[1].x, refs[1].y, refs[1].z)


def test_quaternion_from_matrix_matches_scipy_everywhere() -> None:
    rotations = [*Rotation.random(2000, random_state=1)]
    rotations += [Rotation.from_rotvec(np.pi * axis) for axis in np.eye(3)]  # half turns: every branch
    rotations += [Rotation.from_rotvec((np.pi - 1e-9) * np.array([0.6, 0.0, -0.8])), Rotation.identity()]
    for r in rotations:
        w, x, y, z = quat_wxyz_from_matrix(r.as_matrix().ravel().tolist())
        qx, qy, qz, qw = r.as_quat(canonical=True)
        assert (w, x, y, z) == pytest.approx((qw, qx, qy, qz), abs=1e-12)
        assert w >= 0.0


def test_mocap_noise_is_numpys_normal_stream_and_the_rate_is_exact(config: SimConfig) -> None:
    model = MocapModel(config.mocap)
    rng = np.random.default_rng(config.mocap.seed)
    p = [0.3, -1.2, -0.9]
    for step in range(1, 10001):
        t_s = step * 0.001
        if model.due(t_s):
            frame = model.capture(t_s, np.array(p), np.eye(3))
            expected = np.array(p) + rng.normal(0.0, config.mocap.position_noise_m, 3)
            rotvec = rng.normal(0.0, config.mocap.attitude_noise_rad, 3)
            assert frame.position_ned_m == tuple(expected)  # the same draws, bit for bit
            w, x, y, z = frame.quat_wxyz
            assert (Rotation.from_quat([x, y, z, w]).inv() * Rotation.from_rotvec(rotvec)).magnitude() < 1e-12
    assert frame.sequence == 999  # 100 Hz for 10 s


def test_a_flying_step_costs_a_few_microseconds(config: SimConfig) -> None:
    sim = Simulation(config, truth_sink=lambda row: None, mocap_sink=lambda frame: None)
    bias = config.imu.gyro_bias_rad_s
    for _ in range(120):
        sim.on_setpoint(0.0, bias)
        sim.advance_to(sim.t_s + 0.01)
    assert sim.command(mavlink.MAV_CMD_DO_SET_MODE, (1, 6, 0, 0, 0, 0, 0)) == 0
    assert sim.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0, 0, 0, 0, 0, 0)) == 0
    start_s = time.process_time()
    for _ in range(300):  # 3 s of flight, setpoints at 100 Hz
        sim.on_setpoint(0.6, bias)
        sim.advance_to(sim.t_s + 0.01)
    step_us = (time.process_time() - start_s) / 3000 * 1e6
    print(f"Simulation.step flying in OFFBOARD, truth and mocap sinks: {step_us:.1f} us")
    assert not sim.quad.on_ground
    assert step_us < 40.0  # ~3 us here with the inner loop compiled (sim_bridge.kernel; ~11 us in Python)
