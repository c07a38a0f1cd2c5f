"""Status and event lines to stdout / stderr that never block the control loop.

A reader that stops reading a pipe (a script that only wanted the first status line) would
otherwise fill it, and the next print would stop the event loop, the ticks with it, until the
mocap-loss failsafe lands the fleet. When the fd is a pipe or a file, writes are non-blocking: a
line that does not fit now waits whole in `pending`, and further lines are dropped (counted in
`dropped`) until it has gone out, so the stream stays line-aligned.
"""

from __future__ import annotations

import os


class LineWriter:
    def __init__(self, fd: int):
        self.fd = fd
        self.dropped = 0
        self._pending = b""
        self._was_blocking = os.get_blocking(fd)
        self._nonblocking = not os.isatty(fd)  # never change a terminal the shell shares
        if self._nonblocking:
            os.set_blocking(fd, False)

    def line(self, text: str) -> None:
        if self._pending:
            self._flush()
        if self._pending:
            self.dropped += 1
            return
        self._pending = (text + "\n").encode()
        self._flush()

    def _flush(self) -> None:
        try:
            written = os.write(self.fd, self._pending)
        except BlockingIOError:
            return
        except BrokenPipeError:  # the reader has gone: nothing to keep
            self._pending = b""
            self.dropped += 1
            return
        self._pending = self._pending[written:]

    def close(self) -> None:
        """Give the pending line a last (blocking) chance and restore the fd's mode."""
        if self._nonblocking:
            os.set_blocking(self.fd, self._was_blocking)
        if self._pending:
            try:
                os.write(self.fd, self._pending)
            except OSError:
                pass
            self._pending = b""
