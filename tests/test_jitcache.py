"""groundstation.jitcache: a compiled function cached by numba is compiled again when a helper it
compiles in from another file changes (numba alone would hand back the old machine code)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
HELPER = '''
from numba.extending import register_jitable


@register_jitable
def scale(x):
    return {factor} * x
'''
MODULE = '''
from numba import njit

import helper
from groundstation import jitcache

{refresh}


@njit("f8(f8)", cache=True)
def twice_scaled(x):
    return 2.0 * helper.scale(x)
'''


def _run(tmp_path) -> float:
    env = dict(os.environ, PYTHONPATH=f"{tmp_path}{os.pathsep}{REPO}")
    out = subprocess.run([sys.executable, "-c", "import compiled; print(compiled.twice_scaled(1.0))"],
                         cwd=tmp_path, env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    return float(out.stdout)


def _write(tmp_path, factor: float, refresh: bool) -> None:
    (tmp_path / "helper.py").write_text(textwrap.dedent(HELPER.format(factor=factor)))
    line = "jitcache.forget_if_changed(__file__, (helper.__file__,))" if refresh else ""
    (tmp_path / "compiled.py").write_text(textwrap.dedent(MODULE.format(refresh=line)))


def test_a_changed_helper_is_compiled_in_again(tmp_path):
    _write(tmp_path, 3.0, refresh=True)
    assert _run(tmp_path) == 6.0
    stamp = tmp_path / "__pycache__" / "compiled.helpers.sha256"
    assert stamp.exists() and any(p.suffix == ".nbi" for p in stamp.parent.iterdir())  # cached
    index = next(p for p in stamp.parent.iterdir() if p.suffix == ".nbi")
    written = index.stat().st_mtime_ns
    assert _run(tmp_path) == 6.0 and index.stat().st_mtime_ns == written  # nothing changed: loaded, not compiled
    (tmp_path / "helper.py").write_text(textwrap.dedent(HELPER.format(factor=5.0)))
    assert _run(tmp_path) == 10.0


def test_without_it_numba_keeps_the_old_helper(tmp_path):
    """What refresh() is for: numba's own cache key misses the helper's change."""
    _write(tmp_path, 3.0, refresh=False)
    assert _run(tmp_path) == 6.0
    (tmp_path / "helper.py").write_text(textwrap.dedent(HELPER.format(factor=5.0)))
    assert _run(tmp_path) == 6.0
