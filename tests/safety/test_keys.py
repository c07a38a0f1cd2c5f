"""Signing key files: `groundstation keygen` makes them right; a bad one is one clear line, everywhere."""

from __future__ import annotations

import os
import stat
import subprocess
import sys

import pytest

GS = [sys.executable, "-m", "groundstation.cli"]
SIM = [sys.executable, "-m", "sim_bridge.cli"]


def run(cmd, timeout=30):
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


def test_keygen_writes_32_random_bytes_with_mode_0600_and_never_shows_or_overwrites_them(tmp_path):
    path = tmp_path / "k"
    old_umask = os.umask(0)  # even a permissive umask must not widen the mode
    try:
        res = run([*GS, "keygen", str(path)])
    finally:
        os.umask(old_umask)
    assert res.returncode == 0, res.stderr
    key = path.read_bytes()
    assert len(key) == 32 and stat.S_IMODE(path.stat().st_mode) == 0o600
    for shown in (res.stdout + res.stderr, (res.stdout + res.stderr).lower()):
        assert key.hex() not in shown and key.hex().upper() not in shown
    assert run([*GS, "keygen", str(tmp_path / "k2")]).returncode == 0
    assert (tmp_path / "k2").read_bytes() != key
    again = run([*GS, "keygen", str(path)])
    assert again.returncode == 2 and "refusing to overwrite" in again.stderr
    assert path.read_bytes() == key and again.stderr.count("\n") == 1


def _bad_keys(tmp_path):
    missing = tmp_path / "missing.key"
    short = tmp_path / "short.key"
    short.write_bytes(b"\x01" * 31)
    short.chmod(0o600)
    long = tmp_path / "long.key"
    long.write_bytes(b"\x01" * 33)
    long.chmod(0o600)
    readable = tmp_path / "readable.key"
    readable.write_bytes(b"\x01" * 32)
    readable.chmod(0o644)
    return {missing: "no such file", short: "exactly 32 bytes", long: "exactly 32 bytes", readable: "group or others"}


@pytest.mark.parametrize("how", ["--signing-key", "config"])
def test_a_bad_key_file_is_one_line_for_the_ground_station(tmp_path, how):
    for path, problem in _bad_keys(tmp_path).items():
        if how == "config":
            args = ["daemon", "--set", f"link.signing_key_file='{path}'"]
        else:
            args = ["demo", "--headless", "--signing-key", str(path)]
        res = run([*GS, *args])
        assert res.returncode == 2, res.stderr
        assert res.stderr.startswith("groundstation: error: [link] signing_key_file") and problem in res.stderr
        assert res.stderr.count("\n") == 1 and "\x01" not in res.stderr


def test_a_bad_key_file_is_one_line_for_the_simulated_vehicle(tmp_path):
    for path, problem in _bad_keys(tmp_path).items():
        res = run([*SIM, "--signing-key", str(path), "--duration", "1"])
        assert res.returncode == 2 and res.stdout == ""
        assert res.stderr.startswith("sim-vehicle: error: --signing-key") and res.stderr.count("\n") == 1
        assert (problem if "such" not in problem else "No such file") in res.stderr
