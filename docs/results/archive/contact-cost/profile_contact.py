"""Per-phase cost of oracle episodes at level ``none``, and a cProfile of their contact phase.

``python docs/results/archive/contact-cost/profile_contact.py [--profile FILE] [--lean-contact]
[--episodes OBJ:SEED,…]`` prints one JSON line per episode: steps, success, a hash of the
object's trajectory (equal hashes: bit-identical episodes) and, for the contact phase (the
policy in ``close``, ``lift`` or ``hold``) and the rest, the mean step and its parts [ms].
``--profile FILE`` writes the contact phase's cProfile stats (``python -m pstats FILE``).
"""

from __future__ import annotations

import argparse
import cProfile
import hashlib
import json
import time

import numpy as np

from devigrasp.bench.episode import get_task, make_policy
from devigrasp.grasps import grasps_for
from devigrasp.sim.objects import object_com

CONTACT = ("close", "lift", "hold")
EPISODES = "bowl_conical_145:1,mug_squat_095:2,bottle_water_250:3"


def run(obj: str, seed: int, profiler: cProfile.Profile | None, lean_contact: bool) -> dict:
    task = get_task("flat", "none", obj, lean_contact=lean_contact)
    obs = task.reset(seed, object_name=obj)
    policy = make_policy("oracle")
    policy.reset(obs, grasps_for(task.object_spec), task.object_spec.size, com=object_com(task.object_spec))
    digest, parts, res = hashlib.sha1(), {}, None
    for _ in range(task.config.max_steps):
        group = "contact" if policy.phase.value in CONTACT else "other"
        before = dict(task.timings)
        t0 = time.perf_counter()
        if profiler is not None and group == "contact":
            profiler.enable()
        a = policy.act(obs)
        t1 = time.perf_counter()
        res = task.step(a)
        if profiler is not None and group == "contact":
            profiler.disable()
        t2 = time.perf_counter()
        obs = res.observation
        digest.update(obs.object_pose_world.tobytes())
        p = parts.setdefault(group, {"steps": 0, "step": 0.0, "policy": 0.0, "physics": 0.0, "control": 0.0,
                                     "cameras": 0.0})
        p["steps"] += 1
        p["step"] += (t2 - t0) * 1e3
        p["policy"] += (t1 - t0) * 1e3
        for k in ("physics", "control", "cameras"):
            p[k] += task.timings[f"{k}_ms"] - before[f"{k}_ms"]
        if res.terminated or res.truncated:
            break
    row = {"object": obj, "seed": seed, "steps": task.step_index, "success": bool(res.success),
           "trajectory": digest.hexdigest()[:16]}
    for group, p in parts.items():
        n = p.pop("steps")
        row[group] = {"steps": n, **{f"{k}_ms": round(v / n, 2) for k, v in p.items()}}
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", default=EPISODES, metavar="OBJ:SEED,…")
    ap.add_argument("--profile", metavar="FILE", help="write the contact phase's cProfile stats here")
    ap.add_argument("--lean-contact", action="store_true", help="the World's lean_contact physics")
    a = ap.parse_args()
    profiler = cProfile.Profile() if a.profile else None
    for item in a.episodes.split(","):
        obj, _, seed = item.partition(":")
        print(json.dumps(run(obj, int(seed), profiler, a.lean_contact)), flush=True)
    if profiler is not None:
        profiler.dump_stats(a.profile)


if __name__ == "__main__":
    main()
