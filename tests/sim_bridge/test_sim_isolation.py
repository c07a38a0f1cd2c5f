"""sim_bridge plays the hardware: it must not share code (and so convention errors) with the ground station."""

from __future__ import annotations

import ast
from pathlib import Path

import sim_bridge


def test_sim_bridge_imports_nothing_from_groundstation() -> None:
    package_dir = Path(sim_bridge.__file__).parent
    offenders = []
    for path in sorted(package_dir.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            offenders += [f"{path.name}: {n}" for n in names if n.split(".")[0] == "groundstation"]
    assert len(list(package_dir.glob("*.py"))) >= 9
    assert offenders == []
