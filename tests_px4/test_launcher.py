"""sim_bridge.px4_sitl against a real PX4 SIH: it starts, talks MAVLink on the ports its instance
implies, stops cleanly, and nothing is left running whichever way its owner ends (context exit,
Ctrl-C, a forgotten stop at interpreter exit, SIGKILL)."""

import os
import signal
import socket
import struct
import subprocess
import sys
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from px4procs import REPO, pgrep_px4  # noqa: E402
from sim_bridge.px4_sitl import BENCH_PARAMS, FAILSAFE_PARAMS, INSTANCE_ORDER, Px4Error, Px4Sitl  # noqa: E402

mavlink = mavutil.mavlink


def receive(port: int, msg_type: str, timeout_s: float = 10.0):
    """The first `msg_type` arriving on UDP 127.0.0.1:port."""
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="common")
    try:
        return conn.recv_match(type=msg_type, blocking=True, timeout=timeout_s)
    finally:
        conn.close()


def read_param(port: int, sysid: int, name: str, timeout_s: float = 10.0) -> float | None:
    """A parameter's value, asked over PX4's offboard link (udpin on its port: PX4 sends first)."""
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="common")
    try:
        conn.recv_match(type="HEARTBEAT", blocking=True, timeout=timeout_s)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            conn.mav.param_request_read_send(sysid, 1, name.encode(), -1)
            msg = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
            if msg is not None and msg.param_id == name:
                if msg.param_type == mavlink.MAV_PARAM_TYPE_INT32:  # PX4 sends an integer's bytes in the float
                    return struct.unpack("<i", struct.pack("<f", msg.param_value))[0]
                return msg.param_value
        return None
    finally:
        conn.close()


def wait_gone(workdir, timeout_s: float = 10.0) -> list[str]:
    deadline = time.monotonic() + timeout_s
    while pgrep_px4(workdir) and time.monotonic() < deadline:
        time.sleep(0.1)
    return pgrep_px4(workdir)


async def test_the_launcher_starts_px4_sih_and_stops_it_cleanly():
    async with Px4Sitl(params={"MPC_THR_HOVER": 0.45}) as px4:
        workdir, n = px4.workdir, px4.ports.instance
        assert len(pgrep_px4(workdir)) == 1
        assert px4.log_path.parent == workdir and "Ready for takeoff!" in px4.log_text()
        hb = receive(px4.ports.offboard_udp, "HEARTBEAT")  # PX4's offboard link: 14540 + N
        assert hb is not None and hb.get_srcSystem() == n + 1  # PX4's own MAV_SYS_ID for instance N
        assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4 and hb.type == mavlink.MAV_TYPE_QUADROTOR
        truth = receive(px4.ports.display_udp, "HIL_STATE_QUATERNION")  # SIH's display link: 19410 + N
        assert truth is not None and abs(truth.lat * 1e-7 - 47.397742) < 1e-3  # SIH's default origin
        # the environment's parameters, as PX4 applied them (rcS: after the airframe's own)
        assert read_param(px4.ports.offboard_udp, n + 1, "MPC_THR_HOVER") == pytest.approx(0.45)
        assert read_param(px4.ports.offboard_udp, n + 1, "COM_OBL_RC_ACT") == FAILSAFE_PARAMS["COM_OBL_RC_ACT"]
        assert read_param(px4.ports.offboard_udp, n + 1, "CBRK_SUPPLY_CHK") == BENCH_PARAMS["CBRK_SUPPLY_CHK"]
    assert px4.proc.returncode == 0  # SIGTERM: PX4's own clean shutdown
    assert wait_gone(workdir, 0) == []
    assert not workdir.exists()  # its own temporary folder, removed


async def test_a_busy_instance_is_refused_in_one_line_and_a_free_one_picked():
    async with Px4Sitl() as px4:
        n = px4.ports.instance
        second = Px4Sitl(instance=n)
        with pytest.raises(Px4Error, match=f"instance {n} is busy"):
            second.start()
        assert second.proc is None  # nothing started
        assert n == INSTANCE_ORDER[0]  # from the top: away from sim-vehicle's default 14540 + k - 1
        # the next one's offboard port taken by a listener: refused too
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", px4.ports.offboard_udp - 1))
            third = Px4Sitl(instance=n - 1)
            with pytest.raises(Px4Error, match="busy"):
                third.start()
    assert wait_gone(px4.workdir, 0) == []


def test_unknown_parameter_is_a_start_error_naming_it(tmp_path):
    r = subprocess.run([sys.executable, "-m", "sim_bridge.cli", "--px4", "--px4-param", "NO_SUCH_PARAM=1",
                        "--px4-workdir", str(tmp_path / "px4")], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert r.returncode == 1 and r.stdout == ""
    assert r.stderr.strip().splitlines() == [r.stderr.strip()]  # one line
    assert "PX4 has no parameter NO_SUCH_PARAM" in r.stderr
    assert wait_gone(tmp_path / "px4") == []


def _sim_vehicle(tmp_path) -> tuple[subprocess.Popen, str]:
    workdir = tmp_path / "px4"
    proc = subprocess.Popen([sys.executable, "-m", "sim_bridge.cli", "--px4", "--px4-workdir", str(workdir)],
                            stdout=subprocess.PIPE, text=True, cwd=REPO)
    line = proc.stdout.readline()
    assert line.startswith("sim-vehicle ready: px4=") and f"workdir={workdir}" in line, line
    assert len(pgrep_px4(workdir)) == 1
    return proc, workdir


def test_ctrl_c_on_sim_vehicle_stops_px4(tmp_path):
    proc, workdir = _sim_vehicle(tmp_path)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(20) == 0
    assert pgrep_px4(workdir) == []  # stopped before sim-vehicle exited
    assert "PX4 Exiting" in (workdir / "px4.log").read_text()


def test_sigkill_of_the_owner_stops_px4(tmp_path):
    proc, workdir = _sim_vehicle(tmp_path)
    proc.kill()  # no handler runs: PR_SET_PDEATHSIG sends PX4 its SIGTERM
    proc.wait(5)
    assert wait_gone(workdir) == []


def test_a_forgotten_stop_is_done_at_interpreter_exit(tmp_path):
    script = ("import asyncio, sys\n"
              "from sim_bridge.px4_sitl import Px4Sitl\n"
              f"px4 = Px4Sitl(workdir={str(tmp_path / 'px4')!r})\n"
              "px4.start()\n"
              "asyncio.run(px4.wait_ready())\n"
              "print(px4.proc.pid, flush=True)\n"
              "sys.exit(0)  # no stop: the atexit hook's job\n")
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert r.returncode == 0, r.stderr
    assert pgrep_px4(tmp_path / "px4") == []
    assert "PX4 Exiting" in (tmp_path / "px4" / "px4.log").read_text()
