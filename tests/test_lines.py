"""Status lines never block: a pipe nobody reads drops whole lines, counted, and stays line-aligned."""

import os
import time

from groundstation.lines import LineWriter


def test_a_full_pipe_drops_whole_lines_without_blocking():
    r, w = os.pipe()
    try:
        writer = LineWriter(w)
        line = "x" * 1000
        start = time.monotonic()
        for i in range(500):  # 500 kB into a 64 kB pipe nobody reads
            writer.line(f"{i:04d} {line}")
        assert time.monotonic() - start < 1.0
        assert 400 < writer.dropped < 500
        os.set_blocking(r, False)
        data = b""
        while True:
            try:
                chunk = os.read(r, 1 << 16)
            except BlockingIOError:
                break
            data += chunk
        writer.line("last")  # the line that waited goes out whole first
        writer.close()
        data += os.read(r, 1 << 20)
        lines = data.decode().splitlines()
        assert lines[-1] == "last"
        assert all(len(x) == 1005 for x in lines[:-1])  # only whole lines, none cut
        numbers = [int(x[:4]) for x in lines[:-1]]
        assert numbers == sorted(numbers) and numbers[0] == 0
        assert os.get_blocking(w)  # restored
    finally:
        os.close(r)
        os.close(w)
