"""One DeViGrasp episode: the B1 + Z1 walks to the table, grasps and lifts under degraded vision.

Headless by default; prints the outcome and writes an MP4 (overview camera with the degraded
forward and wrist views inset) under ``outputs/``.

    python examples/grasp_demo.py                          # flat, difficult, a seen object, thm
    python examples/grasp_demo.py --object box_cube_050 --level hard --estimator kalman --seed 3
    python examples/grasp_demo.py --terrain stairs --gui   # watch it in the PyBullet window
    python examples/grasp_demo.py --steps 10 --no-video    # a short smoke run
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # runs from a checkout without installing, too

from devigrasp.bench.episode import VideoRecorder, run_task_episode  # noqa: E402
from devigrasp.policies import CLASSICAL_ESTIMATORS, ClassicalGraspPolicy  # noqa: E402
from devigrasp.task import GraspTask, TaskConfig  # noqa: E402
from devigrasp.sim import TERRAINS  # noqa: E402
from perception import LEVELS  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--terrain", default="flat", choices=TERRAINS)
    p.add_argument("--level", default="difficult", choices=list(LEVELS))
    p.add_argument("--object", default="mug_classic_090", help="library name or a .urdf/.obj/.stl path")
    p.add_argument("--estimator", default="thm", choices=CLASSICAL_ESTIMATORS)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=150, help="high-level steps at most (0.16 s each)")
    p.add_argument("--gui", action="store_true", help="open the PyBullet window")
    p.add_argument("--out", type=Path, default=REPO / "outputs")
    p.add_argument("--no-video", action="store_true")
    args = p.parse_args(argv)

    t0 = time.perf_counter()
    with GraspTask(TaskConfig(terrain=args.terrain, level=args.level, object=args.object), gui=args.gui) as task:
        policy = ClassicalGraspPolicy(args.estimator)
        video = None
        if not args.no_video:
            video_path = args.out / f"grasp_demo_{args.terrain}_{args.level}_{args.estimator}_{args.seed}.mp4"
            video = VideoRecorder(video_path)
        try:
            out = run_task_episode(task, policy, args.seed, max_steps=args.steps, recorder=video)
        finally:
            if video is not None:
                video.close()
    wall = time.perf_counter() - t0
    verdict = "SUCCESS" if out.success else f"failed ({out.failure_reason})"
    print(f"{verdict}: {out.object} ({out.category}) on {args.terrain}, level {args.level}, estimator "
          f"{args.estimator}, seed {args.seed}: {out.steps} steps ({out.steps * 0.16:.1f} s simulated) in {wall:.1f} s")
    t = out.timings
    print(f"per step: {t['step_ms']:.1f} ms (physics {1e3 * t['physics_s'] / max(1, out.steps):.1f}, control "
          f"{1e3 * t['control_s'] / max(1, out.steps):.1f}, cameras {1e3 * t['cameras_s'] / max(1, out.steps):.1f}, "
          f"policy+perception {1e3 * t['policy_s'] / max(1, out.steps):.1f})")
    for line in out.log:
        print(f"  {line}")
    if video is not None:
        print(f"video: {video.path} ({video.frames} frames)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
