"""`groundstation tui --sim`: the simulated vehicle as its own process, as `groundstation demo` runs it.

`plan` picks the ports and writes the command line; `launch` starts it (in the TUI's daemon, which
owns the vehicle: it must outlive the TUI).

The two processes talk only over UDP (MAVLink 2, the mocap stream and the hand port), on free ports
of 127.0.0.1 unless a `--vehicle udpin:HOST:PORT` names the MAVLink one. With `count` N > 1 one
`sim-vehicle --count N` simulates the fleet: vehicle k has sysid + k − 1, body quad<k>, MAVLink and
hand port + k − 1 (runs of N free ports), and every body goes to the one mocap port.
"""

from __future__ import annotations

import random
import select
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from groundstation.config import ConfigError

READY_TIMEOUT_S = 20.0
REPO = Path(__file__).resolve().parents[2]


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ephemeral_low() -> int:
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


def free_udp_ports(count: int, attempts: int = 50) -> int:
    """The first of `count` consecutive free UDP ports of 127.0.0.1, below the kernel's ephemeral
    range: the simulators started next bind ephemeral ports of their own, which could otherwise
    land inside the block before the ground station binds it."""
    if count == 1:
        return free_udp_port()
    low = _ephemeral_low()
    for _ in range(attempts):
        first = random.randrange(10000, low - count) if low - count > 10000 else free_udp_port()
        if first + count - 1 > 65535:
            continue
        socks = []
        try:
            for port in range(first, first + count):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", port))
            return first
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise ConfigError(f"no {count} consecutive free UDP ports on 127.0.0.1")


@dataclass
class SimPlan:
    """A `sim-vehicle` command line with its ports chosen: picklable, so the process that plans it
    (the TUI) need not be the one that starts it (the TUI's daemon, `daemonproc`)."""

    cmd: list[str]
    out_dir: Path
    vehicle_url: str  # what the ground station listens on
    mocap: str  # the ground station's --mocap spec
    hand: str  # HOST:PORT of the vehicle's hand port (a fleet: vehicle k's is PORT + k − 1)
    truth_log: Path  # a fleet: vehicle k's is truth_<k>.csv beside it


@dataclass
class SimProcess:
    proc: subprocess.Popen
    vehicle_url: str
    mocap: str
    hand: str
    truth_log: Path
    ready_line: str

    def stop(self, timeout_s: float = 5.0) -> int | None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout_s)
        return self.proc.returncode


def plan(out_dir: Path, scenario: Path | None = None, sysid: int = 1, vehicle_url: str | None = None,
         sim_config: str | None = None, mocap_port: int | None = None, hand_port: int | None = None,
         signing_key: str | None = None, count: int = 1, extra: tuple[str, ...] = ()) -> SimPlan:
    """The command line of `sim-vehicle` (`count` vehicles) on free ports unless given.
    `vehicle_url`, `hand_port`: the first vehicle's (vehicle k's: port + k − 1); `extra`: more flags
    (e.g. a pose server, `--qualisys HOST:PORT`)."""
    if vehicle_url is None:
        host, port = "127.0.0.1", free_udp_ports(count)
        vehicle_url = f"udpin:{host}:{port}"
    else:
        kind, _, rest = vehicle_url.partition(":")
        host, _, port_text = rest.rpartition(":")
        if kind != "udpin" or not port_text.isdigit():
            raise ConfigError(f"--vehicle {vehicle_url!r} with --sim: expected udpin:HOST:PORT (the vehicle sends there)")
        port = int(port_text)
        host = "127.0.0.1" if host in ("", "0.0.0.0") else host
    mocap_port = mocap_port or free_udp_port()
    hand_port = hand_port or free_udp_ports(count)
    truth = out_dir / "truth.csv"
    cmd = [sys.executable, "-m", "sim_bridge.cli", "--mavlink", f"udpout:{host}:{port}",
           "--mocap", f"127.0.0.1:{mocap_port}", "--hand", f"127.0.0.1:{hand_port}", "--truth-log", str(truth),
           "--sysid", str(sysid)]
    if count > 1:
        cmd += ["--count", str(count)]
    if scenario is not None:
        cmd += ["--scenario", str(scenario)]
    if sim_config:
        cmd += ["--config", sim_config]
    if signing_key:  # the vehicle signs with the same key, as in the demo
        cmd += ["--signing-key", signing_key]
    cmd += list(extra)
    return SimPlan(cmd, out_dir, vehicle_url, f"sim:127.0.0.1:{mocap_port}", f"127.0.0.1:{hand_port}", truth)


def launch(p: SimPlan) -> SimProcess:
    """Start the planned `sim-vehicle` and wait for its ready line; ConfigError if it does not come up."""
    err_path = p.out_dir / "sim-vehicle.stderr.txt"  # a file, not a pipe: nothing can fill up and block it
    with err_path.open("w") as err_file:
        proc = subprocess.Popen(p.cmd, stdout=subprocess.PIPE, stderr=err_file, text=True, cwd=REPO)
    deadline = time.monotonic() + READY_TIMEOUT_S
    line = ""
    while time.monotonic() < deadline:
        ready, _, _ = select.select([proc.stdout], [], [], 0.1)
        if ready:
            line = proc.stdout.readline()
            break
        if proc.poll() is not None:
            break
    if not line.startswith("sim-vehicle ready"):
        if proc.poll() is None:
            proc.kill()
        err = err_path.read_text().strip().splitlines()
        raise ConfigError(f"simulated vehicle did not start: {(err[-1] if err else line.strip()) or 'no ready line'}")
    return SimProcess(proc, p.vehicle_url, p.mocap, p.hand, p.truth_log, line.strip())


def start(out_dir: Path, **kw) -> SimProcess:
    """Plan and start `sim-vehicle` in this process (see `plan` for the arguments)."""
    return launch(plan(out_dir, **kw))
