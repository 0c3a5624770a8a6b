"""``python -m devigrasp.grasps``: compute, cache and plot grasp candidates.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import trimesh

from devigrasp.sim.paths import cache_dir
from devigrasp.sim import objects as O

from .cache import _empty_set
from .candidates import DEFAULT_N, DEFAULT_SEED, GRASPS_DIR, GraspParams, sample_grasps
from .grasp_set import FewGraspsWarning, GraspSet, NoGraspFound

def plot_grasps(gs: GraspSet, mesh: trimesh.Trimesh, path: os.PathLike, axis_length: float = 0.04) -> Path:
    """PNG of the mesh with each grasp's approach axis (coloured by score) and its contacts."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    fig = plt.figure(figsize=(6, 6), dpi=100)
    ax = fig.add_subplot(projection="3d")
    ax.add_collection3d(Poly3DCollection(mesh.triangles, facecolor=(0.7, 0.7, 0.75, 0.25), edgecolor=(0.5, 0.5, 0.5, 0.08),
                                         linewidths=0.2))
    cmap = plt.get_cmap("viridis")
    o = gs.poses[:, :3, 3]
    segs = np.stack([o - axis_length * gs.approach, o], axis=1)
    ax.add_collection3d(Line3DCollection(segs, colors=cmap(gs.scores), linewidths=1.2))
    fixed, moving = gs.contacts()
    ax.scatter(*fixed.T, s=6, c="k", depthshade=False, label="fixed jaw")
    ax.scatter(*moving.T, s=6, c="r", depthshade=False, label="moving jaw")
    lo = np.minimum(mesh.bounds[0], segs.reshape(-1, 3).min(0))
    hi = np.maximum(mesh.bounds[1], segs.reshape(-1, 3).max(0))
    c, r = (lo + hi) / 2, (hi - lo).max() / 2
    ax.set_xlim(c[0] - r, c[0] + r), ax.set_ylim(c[1] - r, c[1] + r), ax.set_zlim(max(0, c[2] - r) - 0.005, c[2] + r)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x [m]"), ax.set_ylabel("y [m]"), ax.set_zlabel("z [m]")
    ax.set_title(f"{gs.object_name}: {len(gs)} grasps (approach axes, colour = score)", fontsize=9)
    ax.legend(loc="upper left", fontsize=7)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


@dataclass(frozen=True)
class CliArgs:
    """``python -m devigrasp.grasps`` arguments."""

    objects: tuple[str, ...]
    """Library names or user file paths (``--all``: every library object)."""
    n: int = DEFAULT_N
    seed: int = DEFAULT_SEED
    out: Path | None = None
    """Output folder; default: ``assets/grasps`` for library objects, the cache for user files."""
    plot: Path | None = None
    progress: bool = True


def parse_args(argv: Sequence[str] | None = None) -> CliArgs:
    ap = argparse.ArgumentParser(prog="python -m devigrasp.grasps",
                                 description="Sample and cache antipodal grasp candidates for the Z1 gripper.")
    which = ap.add_mutually_exclusive_group(required=True)
    which.add_argument("--all", action="store_true", help="every library object (seen and unseen)")
    which.add_argument("--object", action="append", metavar="NAME", help="a library name or a .urdf/.obj/.stl path "
                                                                           "(repeatable)")
    ap.add_argument("--n", type=int, default=DEFAULT_N, help="grasps per object (default %(default)s)")
    ap.add_argument("--seed", type=int, default=DEFAULT_SEED)
    ap.add_argument("--out", type=Path, help="output folder (default: assets/grasps for library objects)")
    ap.add_argument("--plot", type=Path, metavar="DIR", help="write DIR/<name>.png per object")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    a = ap.parse_args(argv)
    objects = tuple(s.name for s in O.object_library()) if a.all else tuple(a.object)
    return CliArgs(objects, a.n, a.seed, a.out, a.plot, not a.no_progress)


def main_args(args: CliArgs) -> int:
    from tqdm import tqdm

    rows, t_all = [], time.perf_counter()
    bar = tqdm(args.objects, desc="grasps", unit="obj", disable=not args.progress, file=sys.stderr)
    for name in bar:
        bar.set_postfix_str(Path(name).name)
        spec = O.resolve_object(name)
        t0 = time.perf_counter()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", FewGraspsWarning)
                gs = sample_grasps(spec, n=args.n, seed=args.seed)
        except NoGraspFound as exc:  # recorded as an empty set, so grasps_for does not retry
            gs = _empty_set(spec, args.n, args.seed, GraspParams(), exc.stats)
        folder = args.out or (GRASPS_DIR if spec.source_path is None else None)
        if folder is None:
            path = cache_dir("grasps") / f"{spec.name}-{gs.params['key'][:16]}.npz"
        else:
            path = Path(folder) / f"{spec.name}.npz"
        gs.to_npz(path)
        if args.plot and len(gs):
            plot_grasps(gs, O.object_mesh(spec), Path(args.plot) / f"{spec.name}.png")
        rows.append((spec.name, spec.category, len(gs), time.perf_counter() - t0, str(path)))
    total = time.perf_counter() - t_all
    print(f"{'object':<24} {'category':<8} {'grasps':>6} {'s':>6}  file")
    for name, cat, count, secs, where in rows:
        print(f"{name:<24} {cat:<8} {count:>6} {secs:>6.2f}  {where}")
    cats = Counter()
    for _, cat, count, _, _ in rows:
        cats[cat] += count
    print("per category: " + ", ".join(f"{c} {k}" for c, k in sorted(cats.items())))
    short = [r[0] for r in rows if r[2] < args.n]
    print(f"{len(rows)} objects in {total:.1f} s; fewer than {args.n}: {', '.join(short) if short else 'none'}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return main_args(parse_args(argv))
