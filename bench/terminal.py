"""A program in a pseudo-terminal, as in a terminal window: it draws at full speed into the pty
(drained here and thrown away, as a terminal emulator would take it), and keys are typed into it.

For the real `groundstation tui` process in the benchmark (a TUI attached and repainting) and in
the test that SIGKILLs it in flight.
"""

from __future__ import annotations

import fcntl
import os
import signal
import struct
import subprocess
import termios
import threading


class Terminal:
    def __init__(self, cmd: list[str], size: tuple[int, int] = (100, 30), cwd: str | None = None):
        cols, rows = size
        master, slave = os.openpty()
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", rows, cols, 0, 0))
        env = {**os.environ, "TERM": "xterm-256color", "COLUMNS": str(cols), "LINES": str(rows)}
        self.proc = subprocess.Popen(cmd, stdin=slave, stdout=slave, stderr=slave, env=env, cwd=cwd,
                                     start_new_session=True)
        os.close(slave)
        self._master = master
        self.drawn_bytes = 0  # what it wrote to the screen
        self._tail = b""
        self._drain = threading.Thread(target=self._read, name="terminal", daemon=True)
        self._drain.start()

    @property
    def pid(self) -> int:
        return self.proc.pid

    def _read(self) -> None:
        while True:
            try:
                data = os.read(self._master, 65536)
            except OSError:  # EIO: the program and its pty are gone
                return
            if not data:
                return
            self.drawn_bytes += len(data)
            self._tail = (self._tail + data)[-4096:]

    def tail(self) -> str:
        """The last bytes it wrote (an error message after it exits)."""
        return self._tail.decode(errors="replace")

    def type(self, keys: str) -> None:
        os.write(self._master, keys.encode())

    def kill(self) -> None:
        """SIGKILL: no handler, no clean-up, as when the process is killed or its machine fails."""
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(5)

    def close(self, timeout_s: float = 10.0) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        os.close(self._master)
        self._drain.join(2.0)
