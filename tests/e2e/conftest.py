"""Fixtures for end-to-end tests: real processes talking MAVLink 2 and mocap over loopback UDP."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Procs:
    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.mav_port = free_udp_port()
        self.mocap_port = free_udp_port()
        self.truth = tmp / "truth.csv"
        self.children: list[subprocess.Popen] = []

    def sim(self, *extra: str) -> subprocess.Popen:
        cmd = [sys.executable, "-m", "sim_bridge.cli", "--mavlink", f"udpout:127.0.0.1:{self.mav_port}",
               "--mocap", f"127.0.0.1:{self.mocap_port}", "--truth-log", str(self.truth), *extra]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, cwd=REPO)
        self.children.append(proc)
        line = proc.stdout.readline()
        assert line.startswith("sim-vehicle ready"), line
        return proc

    def daemon(self, *extra: str) -> subprocess.Popen:
        cmd = [sys.executable, "-m", "groundstation.cli", "daemon", "--vehicle", f"udpin:127.0.0.1:{self.mav_port}",
               "--mocap", f"sim:127.0.0.1:{self.mocap_port}", "--json", "--set", f"log.dir='{self.tmp}'", *extra]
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


@pytest.fixture
def procs(tmp_path):
    p = Procs(tmp_path)
    yield p
    p.close()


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


os.environ.setdefault("PYTHONUNBUFFERED", "1")
