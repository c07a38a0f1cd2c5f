"""The PX4 SITL suite (`make test-px4`): real PX4 from $PX4_BUILD_DIR, one at a time.

Outside tests/ so that `make test` and CI never collect it. Without PX4_BUILD_DIR the session stops
at once with exit code 2 (nothing is skipped or passed). A file lock serialises whole sessions
across processes (two engineers, or two terminals, on one 2-core machine).
"""

import fcntl
import os
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / "tests"))  # procs.py: UdpRelay, wait_status, read_truth

SESSION_LOCK = "/tmp/px4-sitl-tests.lock"


def pytest_configure(config):
    if not os.environ.get("PX4_BUILD_DIR"):
        pytest.exit("PX4_BUILD_DIR is not set (a PX4 SITL build folder, docs/px4.md)", returncode=2)
    from sim_bridge.px4_sitl import Px4Error, find_build

    try:
        find_build()
    except Px4Error as exc:
        pytest.exit(str(exc), returncode=2)
    config._px4_lock = open(SESSION_LOCK, "w")
    fcntl.flock(config._px4_lock, fcntl.LOCK_EX)  # waits for another PX4 test session to finish


@pytest.fixture
def px4procs(tmp_path):
    from px4procs import Px4Procs

    p = Px4Procs(tmp_path)
    yield p
    p.close()
