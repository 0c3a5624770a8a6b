"""perception depends on numpy, opencv, filterpy and scipy only (DESIGN §1)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = ("pybullet", "torch", "devigrasp", "controllers", "learning", "placo", "pinocchio", "gymnasium", "ray")


def test_perception_imports_no_simulator_torch_or_sibling_package():
    code = (
        "import sys, json\n"
        "import perception, perception.evaluate, perception.bench, perception.synthetic\n"
        "print(json.dumps(sorted(m.split('.')[0] for m in sys.modules)))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    loaded = set(json.loads(out.stdout.strip().splitlines()[-1]))
    bad = sorted(loaded & set(FORBIDDEN))
    assert not bad, f"perception pulled in {bad}"
