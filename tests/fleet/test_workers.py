"""A fleet shared out over worker processes (`groundstation daemon --workers N`): real processes,
UDP, the simulated fleet. One view of the whole fleet (status lines, the control socket), commands
reaching the worker that flies the vehicle, and a worker killed in flight."""

from __future__ import annotations

import os
import re
import signal
import struct
import subprocess
import sys
import time

import numpy as np
import pytest

from groundstation import flightlog
from groundstation.host import CPU_LATENCY_DEVICE
from groundstation.tui.backend import DaemonClient
from procs import REPO, WEIGHED, Procs, free_udp_ports, read_truth, wait_status

N = 4


@pytest.fixture
def procs(tmp_path):
    p = Procs(tmp_path)
    yield p
    p.close()


def _fly(procs, tmp_path, *extra, n: int = N):
    base = free_udp_ports(n + 1)
    procs.mocap_port = base + n
    sim = subprocess.Popen(
        [sys.executable, "-m", "sim_bridge.cli", "--mavlink", f"udpout:127.0.0.1:{base}",
         "--mocap", f"127.0.0.1:{procs.mocap_port}", "--truth-log", str(procs.truth), "--count", str(n)],
        stdout=subprocess.PIPE, text=True, cwd=REPO)
    procs.children.append(sim)
    assert sim.stdout.readline().startswith("sim-vehicle ready")
    daemon = subprocess.Popen(
        [sys.executable, "-m", "groundstation.cli", "daemon", "--vehicles", str(n), "--workers", "2", "--json",
         "--set", f"link.url=udpin:127.0.0.1:{base}", "--mocap", f"sim:127.0.0.1:{procs.mocap_port}",
         "--set", f"log.dir='{tmp_path}'", "--control", str(tmp_path / "gs.sock"), *WEIGHED, *extra],
        stdout=subprocess.PIPE, stderr=open(tmp_path / "daemon.err", "w"), text=True, cwd=REPO)
    procs.children.append(daemon)
    seen: dict[int, dict] = {}

    def all_hovering(status: dict) -> bool:
        seen[status["sysid"]] = status
        return len(seen) == n and all(s["mode"] == "position" for s in seen.values())

    wait_status(daemon, all_hovering, 60.0)
    return daemon, seen


def _cpu_latency_target() -> int | None:
    """The CPU wake-up latency the kernel's PM QoS holds now (µs), None if this user cannot read it."""
    try:
        with open(CPU_LATENCY_DEVICE, "rb") as fh:
            return struct.unpack("=i", fh.read(4))[0]
    except OSError:
        return None


def _worker_pids(tmp_path) -> dict[int, int]:
    text = (tmp_path / "daemon.err").read_text()
    return {int(k): int(pid) for k, pid in re.findall(r"worker (\d) \(pid (\d+)", text)}


def test_two_workers_fly_the_fleet_as_one_daemon_and_a_killed_one_leaves_the_others_flying(procs, tmp_path):
    """(SIGINT landing all vehicles with exit 0 under workers: tests/fleet/test_fleet_flight.py.)
    With [host] cpu_latency_us set, the fleet's parent alone holds the CPU-latency request."""
    before = _cpu_latency_target()
    daemon, seen = _fly(procs, tmp_path, "--set", "host.cpu_latency_us=0")
    assert sorted(seen) == [1, 2, 3, 4]  # every vehicle's status line comes out of the one daemon
    asked = [line for line in (tmp_path / "daemon.err").read_text().splitlines() if "cpu_latency_us" in line
             or "CPU wake-up latency" in line]
    assert len(asked) == 1, asked  # the parent's; the workers ask nothing
    if "held at 0 µs" in asked[0]:
        assert _cpu_latency_target() == 0  # the kernel has it
    else:
        assert "not opened" in asked[0] and before is None
    pids = _worker_pids(tmp_path)
    assert sorted(pids) == [1, 2] and len({daemon.pid, *pids.values()}) == 3
    # each worker is a daemon of its own: its own vehicles' links and flight logs
    for pid in pids.values():
        assert os.path.exists(f"/proc/{pid}")
    client = DaemonClient(tmp_path / "gs.sock", role="control")
    client.connect(10.0)
    try:
        assert [v.sysid for v in client.vehicles] == [1, 2, 3, 4]
        deadline = time.monotonic() + 5.0
        while (client.latest is None or len(client.latest) != N) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert [f.sysid for f in client.latest] == [1, 2, 3, 4]
        assert all(f.mode == "position" and f.connected for f in client.latest)
        # a vehicle command goes to the worker that flies it: vehicle index 3 is worker 2's second
        reply = client.set_admittance_enabled(False, 3).result(10.0)
        assert reply.ok, reply
        deadline = time.monotonic() + 5.0
        while client.latest[3].admittance_enabled and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not client.latest[3].admittance_enabled and all(f.admittance_enabled for f in client.latest[:3])
        # an edit the worker refuses comes back refused, with its reason
        refused = client.edit("threshold_n=-1", 0).result(10.0)
        assert not refused.ok and refused.text
    finally:
        client.close()

    # one flight for both (a fleet's take-off is most of the time): a worker killed in flight
    killed_at = time.monotonic()
    os.kill(pids[2], signal.SIGKILL)  # worker 2 flies vehicles 3 and 4
    # vehicles 1 and 2 go on holding, their worker ticking, for 8 s after the kill
    flying: dict[int, list[str]] = {1: [], 2: []}
    while time.monotonic() < killed_at + 8.0:
        status = wait_status(daemon, lambda s: True, 5.0)
        if status["sysid"] in flying:
            flying[status["sysid"]].append(status["mode"])
    assert all(modes and set(modes) == {"position"} for modes in flying.values()), flying
    err = (tmp_path / "daemon.err").read_text()
    died = [line for line in err.splitlines() if "died" in line]
    assert len(died) == 1 and f"worker 2 (pid {pids[2]}, vehicles v3-v4) died (killed by SIGKILL)" in died[0]
    assert "offboard-loss failsafe" in died[0]
    daemon.send_signal(signal.SIGINT)
    daemon.communicate(timeout=60)
    assert daemon.returncode == 1  # a worker died
    assert _cpu_latency_target() == before  # given back with the daemon
    procs.close()  # the simulator writes its truth logs out
    for k in (3, 4):  # landed by the vehicle's own offboard-loss failsafe (COM_OBL_RC_ACT = AUTO.LAND)
        truth = read_truth(tmp_path / f"truth_{k}.csv")
        assert truth["z_m"].min() < -0.8 and truth["z_m"][-1] > -0.05 and truth["armed"][-1] == 0
    for k in (1, 2):  # flew on until the operator landed them
        log = flightlog.read(next(tmp_path.glob(f"flight-*-v{k}.csv")))
        t = np.array(log["t_s"])
        assert t[-1] > killed_at + 8.0 and log["mode"][-1] == "landed"


def test_a_sigint_while_a_killed_fleet_closes_is_ignored_and_it_exits_0(procs, tmp_path):
    """SIGUSR2 kills every vehicle (forced disarm): the flight is over. A SIGINT half a second later
    finds the workers closing their logs and sockets, and is ignored there and by the supervisor;
    it used to end each worker by the signal (the supervisor: "died (killed by SIGINT)", exit -2)."""
    daemon, _ = _fly(procs, tmp_path, n=2)
    daemon.send_signal(signal.SIGUSR2)
    time.sleep(0.5)
    daemon.send_signal(signal.SIGINT)
    daemon.communicate(timeout=60)
    err = (tmp_path / "daemon.err").read_text()
    assert daemon.returncode == 0, err[-3000:]
    assert "died" not in err and err.count("KILL: forced disarm") == 2
    for k in (1, 2):
        assert flightlog.read(next(tmp_path.glob(f"flight-*-v{k}.csv")))["mode"][-1] == "landed"


def test_each_process_of_a_fleet_runs_under_the_realtime_priority_asked(tmp_path):
    """[host] realtime_priority: the parent and each worker under SCHED_FIFO, each asking for itself
    (where this user may; else each says it was refused). No vehicle answers here, so the processes
    wait idle for a heartbeat (3 s) while their policies are read: a fleet flying under SCHED_FIFO
    would hold the CPUs ahead of the tests that run beside this one."""
    base = free_udp_ports(3)
    err = tmp_path / "daemon.err"
    # on one CPU, which the daemon and its workers inherit: even idle, their start-up (the fleet
    # built, its logs opened) runs ahead of everything else, and on every CPU it stalled the tests
    # beside this one for 0.2-0.5 s (a simulator's mocap stream, seen in CI)
    allowed = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {max(allowed)})
    try:
        daemon = subprocess.Popen(
            [sys.executable, "-m", "groundstation.cli", "daemon", "--vehicles", "2", "--workers", "2",
             "--set", f"link.url=udpin:127.0.0.1:{base}", "--mocap", f"sim:127.0.0.1:{base + 2}",
             "--set", f"log.dir='{tmp_path}'", "--set", "host.realtime_priority=1"],
            stdout=subprocess.DEVNULL, stderr=open(err, "w"), text=True, cwd=REPO)
    finally:
        os.sched_setaffinity(0, allowed)
    try:
        deadline = time.monotonic() + 30.0
        lines: list[str] = []
        while time.monotonic() < deadline:
            lines = [line for line in err.read_text().splitlines() if "real-time priority" in line or "realtime_priority" in line]
            if len(lines) == 3:
                break
            time.sleep(0.05)
        assert len(lines) == 3, err.read_text()  # the parent's, and each worker's for itself
        pids = _worker_pids(tmp_path)
        assert sorted(pids) == [1, 2] and all(f"worker pid {pid}:" in "\n".join(lines) for pid in pids.values())
        held = all("SCHED_FIFO" in line for line in lines)
        assert held or all("refused" in line for line in lines), lines
        policies = [os.sched_getscheduler(pid) for pid in (daemon.pid, *pids.values())]
        assert policies == [os.SCHED_FIFO | os.SCHED_RESET_ON_FORK if held else os.SCHED_OTHER] * 3
        assert all(os.sched_getaffinity(pid) == {max(allowed)} for pid in (daemon.pid, *pids.values()))
    finally:
        daemon.send_signal(signal.SIGINT)
        daemon.wait(30)
