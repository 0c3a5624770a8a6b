"""Record the pose fits of the perf episode suite, then replay them through two checkouts.

    python docs/results/archive/policy-time/pose_fit_ab.py record calls.pkl
    python docs/results/archive/policy-time/pose_fit_ab.py replay calls.pkl BEFORE_DIR AFTER_DIR [--repeats 4]

``record`` runs ``devigrasp.cli.perf``'s episode suite with this checkout and stores every
``estimate_pose`` call of the classical policy (frames, model, support, prior, result).
``replay`` copies each checkout's ``perception`` package under another name, runs every call
through both, alternating which goes first, and prints the mismatches against the recorded
result (position, yaw, covariance, residual, coverage, validity compared exactly) and the
per-call time, the minimum over the repeats.
"""

from __future__ import annotations

import argparse
import importlib
import pickle
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

FIELDS = ("position", "yaw", "covariance", "residual", "coverage", "valid", "reason", "n_pixels")


def record(path: str) -> None:
    import devigrasp.policies.classical.target as target
    from devigrasp.cli.perf import EPISODES, episode_benchmarks

    fit, calls = target.estimate_pose, []

    def recording(frame, model, support, prior):
        out = fit(frame, model, support, prior)
        calls.append((frame, model, support, prior, out))
        return out

    target.estimate_pose = recording
    episode_benchmarks(EPISODES)
    with open(path, "wb") as f:
        pickle.dump(calls, f)
    print(f"{len(calls)} calls -> {path}")


def _same(a, b) -> bool:
    for k in FIELDS:
        x, y = getattr(a, k), getattr(b, k)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if x is None or y is None or not np.array_equal(x, y):
                return False
        elif x != y and not (x != x and y != y):
            return False
    return True


def _as_model(cls, m):
    """The recorded model as an instance of another checkout's ObjectModel (its derived
    tables rebuilt the way that checkout's constructor builds them)."""
    n = object.__new__(cls)
    n.__dict__.update(m.__dict__)
    if "_flat_sdf" in cls.__dataclass_fields__:  # from 9ffa46e: one (cells, 3) table
        object.__setattr__(n, "_flat", np.ascontiguousarray(m._grid.reshape(-1, 3), dtype=np.float64))
        object.__setattr__(n, "_flat_sdf", np.ascontiguousarray(n._flat[:, 0]))
    else:  # before 9ffa46e: one flat table a channel
        object.__setattr__(n, "_flat", tuple(np.ascontiguousarray(m._grid[..., j]).reshape(-1).astype(np.float64)
                                             for j in range(3)))
    return n


def replay(path: str, trees: list, repeats: int) -> None:
    tmp = Path(tempfile.mkdtemp())
    names = []
    for i, tree in enumerate(trees):
        name = f"perception_{i}"
        shutil.copytree(Path(tree) / "perception", tmp / name)
        names.append(name)
    sys.path.insert(0, str(tmp))
    import perception.frame

    poses = [importlib.import_module(n + ".pose") for n in names]
    models = [importlib.import_module(n + ".object_model").ObjectModel for n in names]
    for p in poses:
        p.CameraFrame = perception.frame.CameraFrame  # the recorded frames' class
    with open(path, "rb") as f:
        calls = pickle.load(f)
    cache = [{} for _ in trees]
    t = np.full((len(trees), len(calls)), np.inf)
    bad = [0] * len(trees)
    for rep in range(repeats):
        for j, (frame, model, support, prior, out) in enumerate(calls):
            order = range(len(trees)) if (j + rep) % 2 else reversed(range(len(trees)))
            for i in order:
                m = cache[i].setdefault(id(model), _as_model(models[i], model))
                t0 = time.perf_counter()
                r = poses[i].estimate_pose(frame, m, support, prior)
                t[i, j] = min(t[i, j], time.perf_counter() - t0)
                if rep == 0 and not _same(r, out):
                    bad[i] += 1
    for i, tree in enumerate(trees):
        print(f"{tree}: {len(calls)} calls, {bad[i]} differ from the recording, "
              f"{1000 * t[i].mean():.3f} ms a call (min of {repeats})")
    if len(trees) == 2:
        print(f"ratio {t[1].sum() / t[0].sum():.3f} (median of per-call ratios {np.median(t[1] / t[0]):.3f})")
    shutil.rmtree(tmp)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record")
    r.add_argument("path")
    p = sub.add_parser("replay")
    p.add_argument("path")
    p.add_argument("trees", nargs="+", help="checkouts whose perception package to time")
    p.add_argument("--repeats", type=int, default=4)
    a = ap.parse_args()
    if a.cmd == "record":
        record(a.path)
    else:
        replay(a.path, a.trees, a.repeats)


if __name__ == "__main__":
    main()
