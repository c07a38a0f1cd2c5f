"""Real processes for end-to-end tests: the simulated vehicle and the daemon on free loopback UDP
ports, plus helpers to read the daemon's --json status and the simulator's truth log."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]  # the checkout: the processes run its code, whatever is installed


from groundstation.tui.simproc import free_udp_port, free_udp_ports  # noqa: E402,F401  (the tests' one source of ports)


class Procs:
    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.mav_port = free_udp_port()
        self.mocap_port = free_udp_port()
        self.truth = tmp / "truth.csv"
        self.children: list[subprocess.Popen] = []
        self.mav_relay: UdpRelay | None = None
        self.mocap_relay: UdpRelay | None = None

    def relays(self) -> tuple["UdpRelay", "UdpRelay"]:
        """Put a cuttable relay in the MAVLink and the mocap path; call before sim()."""
        self.mav_relay, self.mocap_relay = UdpRelay(self.mav_port), UdpRelay(self.mocap_port)
        return self.mav_relay, self.mocap_relay

    def sim(self, *extra: str) -> subprocess.Popen:
        relay = self.mav_relay
        mav = relay.listen_port if relay else self.mav_port
        mocap = self.mocap_relay.listen_port if relay else self.mocap_port
        cmd = [sys.executable, "-m", "sim_bridge.cli", "--mavlink", f"udpout:127.0.0.1:{mav}",
               "--mocap", f"127.0.0.1:{mocap}", "--truth-log", str(self.truth), *extra]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, cwd=REPO)
        self.children.append(proc)
        line = proc.stdout.readline()
        assert line.startswith("sim-vehicle ready"), line
        return proc

    def daemon(self, *extra: str) -> subprocess.Popen:
        cmd = [sys.executable, "-m", "groundstation.cli", "daemon", "--vehicle", f"udpin:127.0.0.1:{self.mav_port}",
               "--mocap", f"sim:127.0.0.1:{self.mocap_port}", "--json", "--set", f"log.dir='{self.tmp}'",
               *WEIGHED, *extra]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
        self.children.append(proc)
        return proc

    def close(self) -> None:
        for p in self.children:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in self.children:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
        for r in (self.mav_relay, self.mocap_relay):
            if r is not None:
                r.close()

    def scenario(self, *pushes: tuple[float, float, tuple[float, float, float]], ramp_s: float = 0.2) -> Path:
        """A scenario file of (start_s after take-off, duration_s, force_ned_n) pushes."""
        lines = ['name = "test"', 'time_reference = "takeoff"']
        for start, duration, force in pushes:
            lines += ["[[push]]", f"start_s = {start}", f"duration_s = {duration}",
                      f"force_n = [{force[0]}, {force[1]}, {force[2]}]", f"ramp_s = {ramp_s}"]
        path = self.tmp / "scenario.toml"
        path.write_text("\n".join(lines) + "\n")
        return path

    def events(self) -> str:
        return "".join(p.read_text() for p in self.tmp.glob("*.events.txt"))


def wait_status(proc: subprocess.Popen, predicate, timeout_s: float) -> dict:
    """Read the daemon's --json status lines until one satisfies predicate."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            raise AssertionError(f"daemon exited ({proc.poll()}): {proc.stderr.read()}")
        status = json.loads(line)
        if predicate(status):
            return status
    raise AssertionError("timed out waiting for the daemon status")


def read_truth(path: Path) -> dict:
    from groundstation.report import read_truth as read

    return read(path)



class UdpRelay:
    """A loopback UDP relay between the simulated vehicle and the ground station that a test can
    cut (a lost link / lost mocap) or use to alter what passes (faults injected by the test).

    The vehicle side sends to `listen_port` (a free one unless given: PX4 SITL sends to a fixed
    port); datagrams go on to `target_port`, and replies coming back on that socket return to
    whoever sent last on the vehicle side."""

    def __init__(self, target_port: int, listen_port: int | None = None):
        import threading

        self.listen_port = listen_port or free_udp_port()
        self.target = ("127.0.0.1", target_port)
        self.passing = True
        self.alter = None  # callable(bytes) -> bytes | None, applied to vehicle-side datagrams
        self.forwarded = 0
        self._a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._a.bind(("127.0.0.1", self.listen_port))
        self._b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._b.bind(("127.0.0.1", 0))
        for s in (self._a, self._b):
            s.settimeout(0.2)
        self._peer = None
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._run, args=(self._a, True), daemon=True),
                         threading.Thread(target=self._run, args=(self._b, False), daemon=True)]
        for t in self._threads:
            t.start()

    def _run(self, sock: socket.socket, from_vehicle: bool) -> None:
        while not self._stop.is_set():
            try:
                data, addr = sock.recvfrom(65536)
            except (TimeoutError, OSError):
                continue
            if not self.passing:
                continue
            if from_vehicle:
                self._peer = addr
                if self.alter is not None:
                    data = self.alter(data)
                    if data is None:
                        continue
                self._b.sendto(data, self.target)
                self.forwarded += 1
            elif self._peer is not None:
                self._a.sendto(data, self._peer)

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(1)
        self._a.close()
        self._b.close()


def weighed_sets() -> list[str]:
    """--set options that tell the ground station the simulated vehicle's mass and inertia, as the
    user of a real vehicle would after weighing it (the demo does the same from the sim's ready line)."""
    from sim_bridge.params import load_config

    v = load_config().vehicle
    return ["--set", f"vehicle.mass_kg={v.mass_kg}", "--set", f"vehicle.inertia_kg_m2={list(v.inertia_kg_m2)}"]


WEIGHED = weighed_sets()


PUSH_SHORT = """\
name = "push_short"
description = "push_x shortened: one 1 N +x push for 2 s (0.2 s ramps), 11 s after take-off"
time_reference = "takeoff"
duration_s = 17.0

[[push]]
start_s = 11.0
duration_s = 2.0
force_n = [1.0, 0.0, 0.0]
ramp_s = 0.2
"""
PUSH_SHORT_DURATION_S = 21.0  # land 21 s after the daemon starts: take-off, identification, calibration, the push, a 6 s hold


def push_short_scenario(folder: Path) -> Path:
    """push_x shortened, for flights whose subject is not the push's length: written into `folder`."""
    path = folder / "push_short.toml"
    path.write_text(PUSH_SHORT)
    return path


def assert_good_push_flight(report: dict, events: str) -> None:
    """What a demo flight with one 1 N push must show (issue numbers, from the report)."""
    import pytest

    r = report
    assert r["takeoff_ok"] and r["landed_ok"]
    assert r["max_height_m"] == pytest.approx(1.0, abs=0.08)
    assert r["false_switches"] == 0
    assert len(r["interaction_intervals"]) == 1
    assert r["detect_delay_s"][0] <= 0.3 + 0.2
    # as tests/test_flight_lockstep.py: f̂ on this vehicle (unlike the model) has ~0.05 N of noise per
    # axis on a plateau, 0.07-0.09 N as the 3-axis RMS in these flights alone, 0.11 N once under the
    # full suite's load (a later pose is a noisier f̂); a biased estimate would be well above this
    assert r["force_rms_error_n"] < 0.12
    assert r["apparent_mass_kg"] == pytest.approx(0.5, rel=0.2)
    assert r["apparent_damping_ns_per_m"] == pytest.approx(0.5, rel=0.2)
    assert r["hold_drift"] and r["hold_drift"][0]["drift_m"] < 0.05
    for text in ("OFFBOARD accepted", "armed", "interaction", "touchdown", "disarmed"):
        assert text in events
