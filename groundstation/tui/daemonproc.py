"""`groundstation tui` and `demo` in a terminal: the daemon as the screen's child, in its own session.

The child is `python -m groundstation.tui.daemonproc`: it reads a pickled `Job` on stdin (the config
and daemon options the TUI built, and the simulated vehicle to start, if any), starts the simulated
vehicle, runs `groundstation.daemon.run` and stops the simulator when the daemon ends. Its own
session (no controlling terminal, its own process group) means a closed terminal, a Ctrl-C or a
`kill -9` of the TUI never reaches it: the vehicle flies on, holding, and a later
`groundstation tui --attach` finds it by its control socket. Its stderr (the daemon's event lines)
goes to a file beside the flight log; a daemon that does not start is that file's last line.
"""

from __future__ import annotations

import asyncio
import pickle
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from groundstation import daemon
from groundstation.config import Config, ConfigError
from groundstation.demo import told_what_it_weighs
from groundstation.tui import simproc

READY_TIMEOUT_S = 40.0  # imports, the simulator's start, the daemon's sockets
TRUTH_AFTER_DAEMON_S = 0.5  # the simulator logs the vehicle as the daemon left it (disarmed) before it stops


@dataclass
class Job:
    cfg: Config
    opts: daemon.DaemonOptions
    sim: simproc.SimPlan | None = None


@dataclass
class DaemonChild:
    proc: subprocess.Popen
    path: Path  # its control socket
    stderr_path: Path

    @property
    def pid(self) -> int:
        return self.proc.pid

    def last_line(self) -> str:
        lines = self.stderr_path.read_text(errors="replace").strip().splitlines() if self.stderr_path.exists() else []
        return lines[-1] if lines else f"exit code {self.proc.returncode}"

    def wait_ready(self, timeout_s: float = READY_TIMEOUT_S) -> None:
        """Until its control socket is there; ConfigError with its last line if it ended first."""
        deadline = time.monotonic() + timeout_s
        while not self.path.exists():
            if self.proc.poll() is not None:
                raise ConfigError(f"the ground station did not start: {self.last_line()}")
            if time.monotonic() > deadline:
                raise ConfigError(f"the ground station did not open {self.path} within {timeout_s:.0f} s")
            time.sleep(0.05)

    def wait(self, timeout_s: float) -> int | None:
        try:
            return self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            return None


def start(job: Job, stderr_path: Path) -> DaemonChild:
    """Start the daemon of `job` (which names its control socket: `job.opts.control_path`)."""
    stderr_path.parent.mkdir(parents=True, exist_ok=True)
    with stderr_path.open("w") as err:
        proc = subprocess.Popen([sys.executable, "-m", "groundstation.tui.daemonproc"], stdin=subprocess.PIPE,
                                stdout=subprocess.DEVNULL, stderr=err, start_new_session=True)
    proc.stdin.write(pickle.dumps(job))
    proc.stdin.close()
    return DaemonChild(proc, Path(job.opts.control_path), stderr_path)


def main() -> int:
    job: Job = pickle.load(sys.stdin.buffer)
    sim = None
    try:
        cfg = job.cfg
        if job.sim is not None:
            sim = simproc.launch(job.sim)
            print(sim.ready_line, file=sys.stderr, flush=True)
            cfg = told_what_it_weighs(cfg, sim.ready_line)
        return asyncio.run(daemon.run(cfg, job.opts))
    except (ConfigError, OSError) as exc:
        print(f"groundstation daemon: error: {exc}", file=sys.stderr, flush=True)
        return 2
    finally:
        if sim is not None:
            # the daemon is done and its signal handlers with it: a late SIGINT / SIGTERM must not
            # cut this short and leave the simulator running
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
            time.sleep(TRUTH_AFTER_DAEMON_S)
            sim.stop()


if __name__ == "__main__":
    sys.exit(main())
