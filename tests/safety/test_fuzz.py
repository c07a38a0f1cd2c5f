"""Robustness against bad input, in flight: while the signed daemon and the signed simulated vehicle
(separate processes) hover, 110 000 bad datagrams (seeded) hit the daemon's MAVLink and mocap ports
and the vehicle's MAVLink port over UDP. Nothing crashes or stalls: the daemon's status keeps coming
each second, mocap and setpoints stay at ~100 Hz on both ends, the flight lands normally; every bad
datagram is counted (exactly: sent = counted + dropped by the kernel for a full socket buffer)."""

from __future__ import annotations

import json
import signal
import socket
import statistics
import threading
import time

from fuzz_frames import MavlinkFuzzer, MocapFuzzer
from safety_helpers import new_key, udp_drops

N_GS_MAVLINK, N_SIM_MAVLINK, N_MOCAP = 20_000, 20_000, 15_000
PER_TICK, TICK_S = 30, 0.01  # ~3000 datagrams/s in small bursts
SEED = 20261214


class Lines(threading.Thread):
    """Collect (arrival time, JSON object) from a process's stdout in the background."""

    def __init__(self, stream):
        super().__init__(daemon=True)
        self.stream, self.items = stream, []

    def run(self) -> None:
        for line in self.stream:
            if line.startswith("{"):
                self.items.append((time.monotonic(), json.loads(line)))

    def wait(self, predicate, timeout_s: float) -> dict:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for _, item in reversed(self.items):
                if predicate(item):
                    return item
            time.sleep(0.05)
        raise AssertionError(f"timed out; last: {self.items[-1:]}")

    def between(self, t0: float, t1: float) -> list[tuple[float, dict]]:
        return [(t, s) for t, s in self.items if t0 <= t <= t1]


def _counted(link: dict) -> int:
    return link.get("rejected_datagrams", 0)


def test_fuzz_in_flight_no_crash_no_stall_everything_counted(procs, tmp_path):
    # the bad input, made first (so that making it does not compete with the flight for the CPU)
    gs_fuzz = MavlinkFuzzer(SEED, peer=(1, 1), target_system=255)
    sim_fuzz = MavlinkFuzzer(SEED + 1, peer=(255, 190), target_system=1)
    mocap_fuzz = MocapFuzzer(SEED + 2)
    now = time.time()
    out = ([("gs", gs_fuzz.datagram()) for _ in range(N_GS_MAVLINK)]
           + [("sim", sim_fuzz.datagram()) for _ in range(N_SIM_MAVLINK)]
           + [("mocap", mocap_fuzz.datagram(now)) for _ in range(N_MOCAP)])
    gs_fuzz.rng.shuffle(out)

    key = new_key(tmp_path)
    sim = procs.sim("--signing-key", str(key), "--json-stats")
    sim_lines = Lines(sim.stdout)
    sim_lines.start()
    daemon = procs.daemon("--signing-key", str(key))
    gs_lines = Lines(daemon.stdout)
    gs_lines.start()
    sim_port = int(sim_lines.wait(lambda s: True, 10)["mavlink_local"].rsplit(":", 1)[1])
    addresses = {"gs": ("127.0.0.1", procs.mav_port), "sim": ("127.0.0.1", sim_port),
                 "mocap": ("127.0.0.1", procs.mocap_port)}

    gs_lines.wait(lambda s: s["mode"] == "position", 40)
    time.sleep(1.5)
    ports = (procs.mav_port, sim_port, procs.mocap_port)
    drops0 = [udp_drops(p) for p in ports]
    gs0, sim0 = gs_lines.items[-1][1], sim_lines.items[-1][1]
    t0 = time.monotonic()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        next_s = time.monotonic()
        for i in range(0, len(out), PER_TICK):
            for target, data in out[i:i + PER_TICK]:
                s.sendto(data, addresses[target])
            next_s += TICK_S
            time.sleep(max(0.0, next_s - time.monotonic()))
    t1 = time.monotonic()
    time.sleep(2.5)  # let the receivers drain, and a status line or two arrive
    drops = [udp_drops(p) - d for p, d in zip(ports, drops0)]
    gs1, sim1 = gs_lines.items[-1][1], sim_lines.items[-1][1]
    if daemon.poll() is not None or sim.poll() is not None:  # no crash, no premature landing
        raise AssertionError(f"daemon {daemon.poll()} sim {sim.poll()}: {daemon.stderr.read()[-3000:]}\n"
                             f"{[(s['mode'], s.get('failsafe_reason')) for _, s in gs_lines.items[-8:]]}")

    # no stall: the daemon's status each second, mocap and setpoints at ~100 Hz at both ends, still hovering
    during = gs_lines.between(t0, t1 + 2.5)
    arrivals = [t for t, _ in during]
    assert len(during) >= (t1 - t0) - 1 and max(b - a for a, b in zip(arrivals, arrivals[1:])) < 1.6
    assert all(s["mode"] == "position" and s["armed"] for _, s in during), [s["mode"] for _, s in during]
    mocap_hz = [s["mocap_rate_hz"] for _, s in during]
    assert min(mocap_hz) > 80 and statistics.median(mocap_hz) > 95, mocap_hz
    sent_hz = (during[-1][1]["link"]["setpoints_sent"] - during[0][1]["link"]["setpoints_sent"]) / (arrivals[-1] - arrivals[0])
    sim_during = sim_lines.between(t0, t1 + 2.5)
    got = sim_during[-1][1]["stats"]["setpoints_received"] - sim_during[0][1]["stats"]["setpoints_received"]
    got_hz = got / (sim_during[-1][1]["t_s"] - sim_during[0][1]["t_s"])
    assert sent_hz > 90 and got_hz > 90, (sent_hz, got_hz)
    assert max(abs(v) for v in gs1["position"][:2]) < 0.3 and abs(gs1["position"][2] + 1.0) < 0.2

    # every bad datagram counted, exactly (the kernel's drops for a full buffer are shown by /proc)
    n_gs = _counted(gs1["link"]) - _counted(gs0["link"])
    n_sim = sim1["stats"]["rejected_datagrams"] - sim0["stats"]["rejected_datagrams"]
    mocap = {k: gs1["mocap"][k] - gs0["mocap"][k] for k in ("bad_packets", "other_bodies", "tracking_lost")}
    assert n_gs == N_GS_MAVLINK - drops[0], (n_gs, drops)
    assert n_sim == N_SIM_MAVLINK - drops[1], (n_sim, drops)
    assert mocap["bad_packets"] + mocap["other_bodies"] == N_MOCAP - drops[2] and mocap["tracking_lost"] == 0, (mocap, drops)
    assert sum(drops) < 0.01 * len(out)
    for kind, stats in (("gs", gs1["link"]), ("sim", sim1["stats"])):
        before = gs0["link"] if kind == "gs" else sim0["stats"]
        grew = {k: stats[k] - before[k] for k in ("bad_signature", "unsigned_rejected")}
        assert all(v > 1000 for v in grew.values()), (kind, grew)
        assert stats["replayed"] == 0  # nothing genuine was ever taken for a replay (the guard)
    assert sim1["stats"]["handler_errors"] == 0 and sim1["stats"]["commands_received"] == sim0["stats"]["commands_received"]

    # and the flight ends normally
    daemon.send_signal(signal.SIGINT)
    assert daemon.wait(30) == 0, daemon.stderr.read()[-2000:]
    err = daemon.stderr.read()
    assert "Traceback" not in err and "Exception in callback" not in err
    assert "touchdown" in procs.events() and "disarmed" in procs.events()
    last = sim_lines.wait(lambda s: not s["armed"], 10)
    assert last["position_ned_m"][2] > -0.05
    print(f"\nfuzz: {len(out)} datagrams in {t1 - t0:.1f} s ({len(out) / (t1 - t0):.0f}/s), kernel drops {drops}; "
          f"mavlink kinds {gs_fuzz.kinds} / {sim_fuzz.kinds}; mocap kinds {mocap_fuzz.kinds}; "
          f"mocap {min(mocap_hz):.0f}-{max(mocap_hz):.0f} Hz, setpoints {sent_hz:.0f}/{got_hz:.0f} Hz")
