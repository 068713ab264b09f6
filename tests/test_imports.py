"""Imports run downward: a plant declares its recording without the recorder, so importing a
plant pulls in neither pneuarm.sim nor rerun nor pyarrow (issue 25)."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PLANT_MODULES = sorted(".".join(p.relative_to(ROOT).with_suffix("").parts)
                       for p in (ROOT / "pneuarm" / "plants").rglob("*.py") if p.name != "__init__.py")


def test_no_plant_module_imports_the_simulation_layer():
    """No module under pneuarm/plants imports pneuarm.sim at module level (functions of
    plants/custom/crr.py, a study of the tendon arm, still load scenarios and events)."""
    upward = []
    for name in PLANT_MODULES:
        tree = ast.parse((ROOT / Path(*name.split("."))).with_suffix(".py").read_text())
        for node in tree.body:
            targets = [node.module or ""] if isinstance(node, ast.ImportFrom) else \
                [a.name for a in node.names] if isinstance(node, ast.Import) else []
            upward += [(name, t) for t in targets if t.startswith("pneuarm.sim")]
    assert upward == []


@pytest.mark.parametrize("module", PLANT_MODULES)
def test_importing_a_plant_module_loads_neither_rerun_nor_pyarrow(module):
    code = (f"import sys; import {module}; "
            "print(sorted(m for m in ('rerun', 'pyarrow') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                         env=dict(os.environ, PYTHONPATH=str(ROOT)), timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]", (module, out.stdout)
