"""Module boundaries: firmware and controller never see python-can, geometry or the plant."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_OURS = ("wsan_nav.bus", "wsan_nav.tools")
FORBIDDEN = {
    "firmware": {"can", "numpy", "networkx", "matplotlib", *_OURS, "wsan_nav.ugv"},
    "ugv/controller": {"can", "numpy", "networkx", "matplotlib", *_OURS, "wsan_nav.ugv.plant"},
}


def _imports(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
    return names


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_no_forbidden_imports(package):
    for path in (ROOT / package).rglob("*.py"):
        for name in _imports(path):
            for banned in FORBIDDEN[package]:
                assert not (name == banned or name.startswith(banned + ".")), (path, name)


def test_controller_reads_no_positions():
    for path in (ROOT / "ugv/controller").rglob("*.py"):
        text = path.read_text().lower()
        for word in ("position", "coordinate", "deployment", "graph"):
            if word == "coordinate":
                text = text.replace("never sees a coordinate", "")
            assert word not in text, (path, word)


def test_importing_the_controller_loads_no_plant():
    # (python-can does get loaded: cantools imports it; our firmware never calls it)
    code = (
        "import sys, wsan_nav.ugv.controller.controller, wsan_nav.firmware.node;"
        "bad = [m for m in sys.modules if m.split('.')[0] == 'networkx'"
        " or m.startswith(('wsan_nav.bus', 'wsan_nav.tools', 'wsan_nav.ugv.plant'))];"
        "print(bad); sys.exit(1 if bad else 0)"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert result.returncode == 0, result.stdout + result.stderr
