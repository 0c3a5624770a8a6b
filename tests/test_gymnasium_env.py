"""The Gymnasium convention: ``import devigrasp`` registers ``devigrasp/DeViGrasp-v0`` without
loading the simulator, and ``gymnasium.make`` of that id passes ``check_env``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run(code: str, timeout: float = 300) -> str:
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout.strip().splitlines()[-1]


def test_import_devigrasp_registers_the_id_without_loading_pybullet():
    got = json.loads(_run(
        "import json, sys, devigrasp, gymnasium\n"
        "heavy = sorted(m for m in sys.modules if m.split('.')[0] in ('pybullet', 'pybullet_data', 'placo', "
        "'pinocchio', 'torch') or m.startswith(('devigrasp.task', 'devigrasp.sim')))\n"
        "spec = gymnasium.spec('devigrasp/DeViGrasp-v0')\n"
        "print(json.dumps({'heavy': heavy, 'entry_point': spec.entry_point}))\n"))
    assert got == {"heavy": [], "entry_point": "devigrasp.task.env:DeViGraspEnv"}


def test_check_env_passes_on_gymnasium_make_of_the_id_and_the_old_path_still_works():
    got = json.loads(_run(
        "import json, warnings, devigrasp, gymnasium, numpy as np\n"
        "from gymnasium.utils.env_checker import check_env\n"
        "env = gymnasium.make('devigrasp/DeViGrasp-v0', level='easy', objects='box_cube_050', n_grasps=16)\n"
        "with warnings.catch_warnings(record=True) as caught:\n"
        "    warnings.simplefilter('always')\n"
        "    check_env(env.unwrapped, skip_render_check=True)\n"
        "complaints = sorted({str(w.message) for w in caught if 'infinity' not in str(w.message)})\n"
        "obs, info = env.reset(seed=3)\n"
        "again, _ = env.reset(seed=3)\n"
        "same = all(np.array_equal(obs[k], again[k]) for k in obs)\n"
        "obs, r, term, trunc, info = env.step(env.action_space.sample())\n"
        "ok = bool(np.isfinite(r)) and env.observation_space.contains(obs)\n"
        "env.close()\n"
        "old = gymnasium.make('devigrasp.env:devigrasp/DeViGrasp-v0', level='none', objects='box_cube_050', n_grasps=8)\n"
        "old_ok = old.observation_space['grasp_mask'].shape == (8,)\n"
        "old.close()\n"
        "print(json.dumps({'complaints': complaints, 'same_reset': same, 'step_ok': ok, 'old_path': old_ok, 'type': type(env.unwrapped).__name__}))\n"))
    # check_env raises on a broken API; its warnings too are none but the unbounded Boxes' (depth, poses)
    assert got == {"complaints": [], "same_reset": True, "step_ok": True, "old_path": True, "type": "DeViGraspEnv"}
