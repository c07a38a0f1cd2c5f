"""The daemon's control socket, spoken as docs/control_socket.md writes it (raw JSON lines, no TUI),
against the real `groundstation daemon` with the simulated vehicle on the ground."""

from __future__ import annotations

import json
import os
import socket
import stat
import subprocess
import sys
import time

from procs import REPO, free_udp_port, wait_status

STATUS_HZ = 20.0


class Line:
    """One client of the control socket."""

    def __init__(self, path, role: str):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.connect(str(path))
        self.sock.settimeout(5.0)
        self._buf = b""
        self.seen: list[dict] = []  # every message, in order
        self.send({"type": "hello", "role": role})
        self.hello = self.expect(lambda m: m["type"] == "hello")

    def send(self, *msgs: dict) -> None:
        """In one write: the daemon reads them together."""
        self.sock.sendall(b"".join((json.dumps(m) + "\n").encode() for m in msgs))

    def read(self) -> list[dict]:
        data = self.sock.recv(65536)
        assert data, "the daemon closed the connection"
        self._buf += data
        *lines, self._buf = self._buf.split(b"\n")
        msgs = [json.loads(line) for line in lines if line.strip()]
        self.seen += msgs
        return msgs

    def expect(self, predicate, timeout_s: float = 5.0) -> dict:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for msg in self.read():
                if predicate(msg):
                    return msg
        raise AssertionError("timed out waiting for a message")

    def expect_all(self, *predicates, timeout_s: float = 5.0) -> None:
        """Until each predicate has matched a message, in any order."""
        waiting = list(predicates)
        deadline = time.monotonic() + timeout_s
        while waiting and time.monotonic() < deadline:
            for msg in self.read():
                waiting = [p for p in waiting if not p(msg)]
        assert not waiting, f"{len(waiting)} of {len(predicates)} messages did not come"

    def close(self) -> None:
        self.sock.close()


def on_the_ground(procs, path):
    procs.sim()
    daemon = procs.daemon("--no-takeoff", "--control", str(path))
    wait_status(daemon, lambda s: s["heartbeat_age_s"] is not None, 20)
    return daemon


def test_one_controller_others_watch_commands_are_acked_and_a_kill_goes_first(procs):
    path = procs.tmp / "gs.sock"
    on_the_ground(procs, path)
    kill_path = path.with_suffix(".kill")
    for p in (path, kill_path):
        assert stat.S_IMODE(p.stat().st_mode) == 0o600, p

    ctl = Line(path, "control")
    h = ctl.hello
    assert h["protocol"] == 1 and h["role"] == "control" and h["refused"] is None and len(h["kill_token"]) == 32
    assert h["vehicles"] == [{"sysid": 1, "body": "quad1", "log": h["vehicles"][0]["log"]}]
    assert h["kill_socket"] == str(kill_path) and h["status_hz"] == STATUS_HZ
    frame = ctl.expect(lambda m: m["type"] == "status")["frames"][0]
    assert frame["mode"] == "idle" and frame["connected"] and frame["mass"] == [0.5, 0.5, 0.5]

    # a second controller is refused, with a line naming who holds the controls; it only watches
    view = Line(path, "control")
    assert view.hello["role"] == "view" and view.hello["kill_token"] is None
    assert view.hello["refused"].startswith(f"refused: the controls are held by pid {os.getpid()} (since ")
    view.send({"type": "cmd", "id": 1, "cmd": "hold", "vehicle": 0})
    ack = view.expect(lambda m: m["type"] == "ack")
    assert ack["ok"] is False and ack["error"].startswith("refused: view only, the controls are held by pid ")
    assert view.expect(lambda m: m["type"] == "status")["frames"][0]["sysid"] == 1  # it sees all the same

    # a bad line is answered, and nothing else changes
    ctl.sock.sendall(b"not json\n")
    assert ctl.expect(lambda m: m["type"] == "error")["error"].startswith("bad line")

    # edits: the config's validation, the one line of it; a valid one in force and in the flight events
    ctl.send({"type": "cmd", "id": 2, "cmd": "edit", "vehicle": 0, "text": "M=0"})
    ack = ctl.expect(lambda m: m["type"] == "ack" and m["id"] == 2)
    assert ack["ok"] is False and ack["error"] == "[admittance] mass_kg = 0.0: must be > 0.0"

    # an edit and a kill read together: the kill is acted on first
    ctl.send({"type": "cmd", "id": 3, "cmd": "edit", "vehicle": 0, "text": "M=0.9"},
             {"type": "cmd", "id": 4, "cmd": "kill"})
    ctl.expect_all(lambda m: m["type"] == "done" and m["id"] == 4,
                   lambda m: m["type"] == "done" and m["id"] == 3,
                   lambda m: m["type"] == "status" and m["frames"][0]["mass"] == [0.9, 0.9, 0.9],
                   lambda m: m["type"] == "event" and m["text"] == "operator: edit M=0.9")
    acks = [m for m in ctl.seen if m["type"] == "ack" and m["id"] in (3, 4)]
    assert [(a["id"], a["ok"]) for a in acks] == [(4, True), (3, True)] and acks[0]["via"] == "stream"

    # a kill datagram without the controller's token is ignored (and said so)
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as d:
        d.sendto(json.dumps({"type": "kill", "token": "0" * 32, "id": 9}).encode(), str(kill_path))
    ctl.expect(lambda m: m["type"] == "event" and m["text"] == "kill socket: a datagram from no controller, ignored")
    view.close()
    ctl.close()

    # another daemon cannot take a socket a live one serves: one line, nothing flies
    other = subprocess.run(
        [sys.executable, "-m", "groundstation.cli", "daemon", "--no-takeoff", "--control", str(path),
         "--vehicle", f"udpin:127.0.0.1:{free_udp_port()}", "--mocap", f"sim:127.0.0.1:{free_udp_port()}",
         "--set", f"log.dir='{procs.tmp / 'other'}'"], capture_output=True, text=True, timeout=30, cwd=REPO)
    assert other.returncode == 2 and f"control socket {path}: another ground station serves it" in other.stderr


def test_a_viewer_that_stops_reading_slows_nothing_and_misses_frames_instead(procs):
    path = procs.tmp / "gs.sock"
    on_the_ground(procs, path)
    ctl = Line(path, "control")
    slow = Line(path, "view")  # ... and then it reads nothing for a while
    stall_s = 6.0
    t0 = time.monotonic()
    frames, pinged = [], t0
    while time.monotonic() - t0 < stall_s:
        frames += [m["frames"][0] for m in ctl.read() if m["type"] == "status"]
        if time.monotonic() - pinged > 1.0:  # a controller silent for 5 s loses the controls
            ctl.send({"type": "ping"})
            pinged = time.monotonic()
    # the controller got its frames without a pause, and the loop behind them ran at the mocap rate
    assert len(frames) >= 0.8 * STATUS_HZ * stall_s, len(frames)
    gaps = [b["t"] - a["t"] for a, b in zip(frames, frames[1:])]
    assert max(gaps) < 0.25, max(gaps)
    assert min(f["mocap_rate_hz"] for f in frames[-20:]) > 90

    # what it reads when it reads again: the short backlog the daemon kept for it (its buffers hold
    # ~2 s of frames), then a jump to fresh frames (one monotonic clock on this machine): the frames
    # in between were dropped, not queued, and not waited for
    late = []
    while not late or late[-1]["t"] < time.monotonic() - 0.5:
        late.append(slow.expect(lambda m: m["type"] == "status")["frames"][0])
    assert len(late) < 0.6 * STATUS_HZ * stall_s, len(late)
    assert max(b["t"] - a["t"] for a, b in zip(late, late[1:])) > 2.0
    slow.close()
    gone = ctl.expect(lambda m: m["type"] == "event" and "status frames were not sent to it" in m["text"])
    dropped = int(gone["text"].split(" left: ")[1].split()[0])
    assert dropped >= 0.3 * STATUS_HZ * stall_s, gone["text"]
    ctl.close()
