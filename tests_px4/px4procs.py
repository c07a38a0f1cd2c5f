"""Real processes for the PX4 suite: `sim-vehicle --px4` (PX4 SIH and its truth log, or with an
airframe PX4 flying the built-in simulator's physics through sim_bridge.hil) and the ground-station
daemon flying it (on `--mocap vehicle` for SIH, on the simulated mocap stream for HIL), optionally
through cuttable UDP relays on the vehicle link and on the mocap stream."""

from __future__ import annotations

import json
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from procs import UdpRelay, free_udp_port, read_truth

REPO = Path(__file__).resolve().parents[1]
PX4_READY_TIMEOUT_S = 120.0  # sim-vehicle gives up after its own 60 s and says why
# PX4 SIH's clock runs ~2 % slower than the host's on this 2-core machine (sih.cpp sleeps a fixed
# interval after each step's work: docs/px4.md); a ground station that maps time_boot_ms with a
# minimum-offset window then sees its poses age ~20 ms/s. Flights whose subject is something else
# (the failsafes) run SIH this much faster, which puts its clock at or above the host's.
CLOCK_MATCHED_SPEED = 1.03
# This 2-core machine, shared, stalls a process for 100-150 ms now and then (measured with the HIL
# simulator alone: its timers up to 42 ms late, with PX4 and a ground station up to 150 ms): that is a
# mocap loss to the ground station's 0.1 s ([safety] mocap_coast_s, max_pose_age_s). Flights whose
# subject is not the mocap stream give it this much more.
STALL_TOLERANT_S = 0.3
STALL_TOLERANT = ("--set", f"safety.mocap_coast_s={STALL_TOLERANT_S}", "--set", f"safety.max_pose_age_s={STALL_TOLERANT_S}")


def pgrep_px4(workdir: Path) -> list[str]:
    """The PX4 processes running in `workdir` (`pgrep -f bin/px4`, narrowed to this run)."""
    out = subprocess.run(["pgrep", "-af", "bin/px4"], capture_output=True, text=True).stdout
    return [line for line in out.splitlines() if f"-w {workdir}" in line]


class Daemon:
    """`groundstation daemon ... --json`: its status lines, read as they come (a pipe nobody reads
    would make the daemon drop lines)."""

    def __init__(self, cmd: list[str]):
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
        self.statuses: list[dict] = []
        self.stderr: list[str] = []
        self._queue: queue.Queue[dict] = queue.Queue()
        self._threads = [threading.Thread(target=self._read_stdout, daemon=True),
                         threading.Thread(target=self._read_stderr, daemon=True)]
        for t in self._threads:
            t.start()

    def _read_stdout(self) -> None:
        for line in self.proc.stdout:
            status = json.loads(line)
            self.statuses.append(status)
            self._queue.put(status)

    def _read_stderr(self) -> None:
        for line in self.proc.stderr:
            self.stderr.append(line)

    def wait_status(self, predicate, timeout_s: float) -> dict:
        """The next status line satisfying predicate; AssertionError on timeout or exit."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                status = self._queue.get(timeout=0.2)
            except queue.Empty:
                if self.proc.poll() is not None and self._queue.empty():
                    raise AssertionError(f"daemon exited ({self.proc.returncode}): {''.join(self.stderr)}") from None
                continue
            if predicate(status):
                return status
        raise AssertionError(f"timed out waiting for the daemon status; its events:\n{''.join(self.stderr)}")

    def wait(self, timeout_s: float) -> int:
        code = self.proc.wait(timeout_s)
        for t in self._threads:
            t.join(2)
        return code

    def signal(self, sig: int) -> None:
        self.proc.send_signal(sig)

    @property
    def last(self) -> dict:
        return self.statuses[-1]


class Px4Procs:
    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.truth = tmp / "truth.csv"
        self.workdir = tmp / "px4"
        self.sim: subprocess.Popen | None = None
        self.ready: dict[str, str] = {}
        self.daemons: list[Daemon] = []
        self.relay: UdpRelay | None = None
        self.airframe: str | None = None  # HIL: the simulated airframe PX4 flies
        self.mocap_port: int | None = None  # HIL: where the ground station reads the mocap stream
        self.mocap_relay: UdpRelay | None = None
        self.sim_stderr = ""

    @property
    def port(self) -> int:
        """Where PX4's offboard link sends (14540 + instance)."""
        return int(self.ready["mavlink"].rsplit(":", 1)[1])

    def vehicle(self, *params: str, speed: float | None = None, airframe: str | None = None,
                scenario: str | None = None, mocap_relay: bool = False) -> dict[str, str]:
        """Start PX4 (`sim-vehicle --px4`, PX4_BUILD_DIR) with NAME=VALUE params: SIH, or with `airframe`
        PX4 flying that simulated airframe (its mocap stream through a cuttable relay with
        mocap_relay=True); its ready line's fields."""
        cmd = [sys.executable, "-m", "sim_bridge.cli", "--px4", "--truth-log", str(self.truth),
               "--px4-workdir", str(self.workdir)]
        for p in params:
            cmd += ["--px4-param", p]
        if speed is not None:
            cmd += ["--px4-speed", str(speed)]
        if airframe is not None:
            self.airframe, self.mocap_port = airframe, free_udp_port()
            target = self.mocap_port
            if mocap_relay:
                self.mocap_relay = UdpRelay(self.mocap_port)
                target = self.mocap_relay.listen_port
            cmd += ["--airframe", airframe, "--mocap", f"127.0.0.1:{target}"]
        if scenario is not None:
            cmd += ["--scenario", scenario]
        self.sim = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
        line = self.sim.stdout.readline()
        if not line.startswith("sim-vehicle ready: "):
            self.sim.wait(PX4_READY_TIMEOUT_S)
            raise AssertionError(f"sim-vehicle --px4 exited {self.sim.returncode}: {self.sim.stderr.read()}")
        self.ready = dict(word.split("=", 1) for word in line.split()[2:])
        return self.ready

    def daemon(self, *extra: str, relay: bool = False) -> Daemon:
        """The daemon on PX4's offboard link (through a cuttable relay with relay=True)."""
        port = self.port
        if relay:
            port = free_udp_port()
            self.relay = UdpRelay(port, listen_port=self.port)
        cmd = [sys.executable, "-m", "groundstation.cli", "daemon", "--vehicle", f"udpin:127.0.0.1:{port}",
               "--json", "--set", f"log.dir='{self.tmp}'"]
        if self.airframe is None:
            cmd += ["--mocap", "vehicle"]
        else:  # a mocap lab: the simulated stream, forwarded to PX4 as ODOMETRY; the vehicle weighed
            cmd += ["--mocap", f"sim:127.0.0.1:{self.mocap_port}", "--set", f"vehicle.mass_kg={self.ready['mass_kg']}"]
        self.daemons.append(Daemon(cmd + list(extra)))
        return self.daemons[-1]

    def read_truth(self, settle_s: float = 0.0, timeout_s: float = 10.0) -> dict:
        """The truth log once it holds a row at least `settle_s` newer than now (it is flushed every 0.5 s)."""
        until = time.monotonic() + settle_s
        deadline = until + timeout_s
        while True:
            t = read_truth(self.truth) if self.truth.exists() else {}
            if (t and t["t_mono_s"][-1] >= until) or time.monotonic() > deadline:
                return t
            time.sleep(0.2)

    def events(self) -> str:
        return "".join(p.read_text() for p in self.tmp.glob("*.events.txt"))

    def px4_log(self) -> str:
        path = self.workdir / "px4.log"
        return path.read_text(errors="replace") if path.exists() else ""

    def stop_vehicle(self, timeout_s: float = 15.0) -> int:
        """SIGINT to sim-vehicle, as Ctrl-C would: it stops PX4, then exits (its stderr in sim_stderr)."""
        self.sim.send_signal(signal.SIGINT)
        _, self.sim_stderr = self.sim.communicate(timeout=timeout_s)
        return self.sim.returncode

    def close(self) -> None:
        for d in self.daemons:
            if d.proc.poll() is None:
                d.proc.kill()
                d.proc.wait(5)
        for relay in (self.relay, self.mocap_relay):
            if relay is not None:
                relay.close()
        if self.sim is not None and self.sim.poll() is None:
            try:
                self.stop_vehicle()
            except subprocess.TimeoutExpired:
                self.sim.kill()  # PX4 follows: PR_SET_PDEATHSIG
                self.sim.wait(5)
