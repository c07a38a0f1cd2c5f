"""Shared test helpers live beside this file (lockstep.py, procs.py): make them importable from
every test folder."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
