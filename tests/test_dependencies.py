"""The dependency arrows of DESIGN §1: perception ← nothing of ours; controllers ← nothing of
ours; learning ← perception only; and only devigrasp imports the simulator.

Each package (with its submodules) is imported in a fresh interpreter and the top-level
modules it pulled in are checked against what it must not touch.
"""

from __future__ import annotations

import json
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
OURS = ("devigrasp", "controllers", "perception", "learning")
FORBIDDEN = {
    "perception": {"pybullet", "torch", "placo", "pinocchio", "gymnasium", "ray", *OURS} - {"perception"},
    "controllers": {"pybullet", "torch", "gymnasium", "ray", "devigrasp", "perception", "learning"},
    "learning": {"pybullet", "devigrasp", "controllers"},
}


def _submodules(package: str) -> list[str]:
    path = ROOT / package
    mods = [package]
    for info in pkgutil.walk_packages([str(path)], prefix=f"{package}."):
        if not info.name.split(".")[-1].startswith("_") or info.ispkg:
            mods.append(info.name)
    return mods


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_package_imports_only_what_it_may(package):
    mods = [m for m in _submodules(package) if not m.endswith("__main__")]
    code = (
        "import sys, json, importlib\n"
        f"mods = {mods!r}\n"
        "skipped = []\n"
        "for m in mods:\n"
        "    try:\n"
        "        importlib.import_module(m)\n"
        "    except ImportError as exc:\n"
        "        if getattr(exc, 'name', None) in ('torch', 'ray'):\n"
        "            skipped.append(m)  # an optional extra that is not installed\n"
        "        else:\n"
        "            raise\n"
        "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    loaded = set(json.loads(out.stdout.strip().splitlines()[-1]))
    bad = sorted(loaded & FORBIDDEN[package])
    assert not bad, f"{package} pulled in {bad}"


FLOORS = ("sim", "grasps", "task", "policies", "bench", "training", "cli")
"""devigrasp's folders from the ground up (DESIGN §1): each imports only those below it."""


def _devigrasp_imports(path: Path) -> set[str]:
    """The devigrasp folders a module imports (at module level or inside functions)."""
    import ast

    module = ".".join(path.relative_to(ROOT).with_suffix("").parts)
    package = module.rsplit(".", 1)[0] if path.name != "__init__.py" else module.removesuffix(".__init__")
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                names = [".".join(base + ([node.module] if node.module else []))]
                if not node.module:
                    names = [f"{names[0]}.{a.name}" for a in node.names]
            else:
                names = [node.module or ""]
        else:
            continue
        found |= {n.split(".")[1] for n in names if n.startswith("devigrasp.") and n.count(".") >= 1}
    return found


def test_devigrasp_folders_import_only_the_floors_below():
    bad = []
    for floor, name in enumerate(FLOORS):
        for path in sorted((ROOT / "devigrasp" / name).rglob("*.py")):
            for other in _devigrasp_imports(path) - {name}:
                if other not in FLOORS or FLOORS.index(other) > floor:
                    bad.append(f"{path.relative_to(ROOT)} imports devigrasp.{other}")
    assert not bad, "\n".join(bad)
    top = {p.name for p in (ROOT / "devigrasp").iterdir() if p.name not in ("__init__.py", "py.typed", "__pycache__")}
    assert top == set(FLOORS) | {"env.py"}, f"devigrasp/ holds {sorted(top)}"
