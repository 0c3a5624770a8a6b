"""Use DeViGrasp's perception library on your own robot's camera frames.

Your robot supplies, per camera and per control step, a target mask (from any segmenter),
the depth image [m], the intrinsics K and the camera pose in a world/odometry frame. The
library turns them into a world-frame target estimate that survives dropouts, occlusions
and noisy depth. Here the "robot" is the analytic two-camera scene of
``perception.synthetic``; replace ``grab_frames`` with your driver.

    python examples/perception_on_your_robot.py [--steps N] [--level difficult] [--estimator thm] [--model]

``--model``: the robot knows the object's mesh (here a sphere of the ball's radius), so each
frame gives a pose measurement (``perception.estimate_pose``: the model's silhouette fitted to
the mask, on the surface it rests on) instead of the visible surface's centre, and the
estimator fuses those; the error is that of the object frame's origin (the ball's base).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a source checkout

from perception import (  # noqa: E402
    LEVELS,
    CameraFrame,
    Degrader,
    DescriptorConfig,
    ObjectModel,
    describe_view,
    estimate_pose,
    make_estimator,
)
from perception.synthetic import BALL_SURFACE_OFFSET, BallScene  # noqa: E402


def grab_frames(scene: BallScene, step: int) -> list[CameraFrame]:
    """Stand-in for your camera driver: one CameraFrame per camera.

    With a real robot this is, per camera::

        CameraFrame(mask=seg == target_id,            # (H, W) bool
                    depth=depth_mm.astype(np.float32) / 1000.0,  # (H, W) metres
                    K=K,                               # 3x3 pinhole intrinsics
                    T_world_camera=T,                  # 4x4, from odometry x extrinsics
                    view="wrist", time=stamp)
    """
    return scene.frames(step)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=60, help="control steps to run")
    p.add_argument("--level", default="difficult", choices=list(LEVELS), help="synthetic degradation to add")
    p.add_argument("--estimator", default="thm", help="raw, ema, kalman or thm")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--model", action="store_true", help="fit the object's known model instead")
    a = p.parse_args(argv)

    scene = BallScene(seed=a.seed, steps=max(a.steps, 1))
    truth = scene.target
    # Your robot would not degrade its frames; the benchmark does, to test robustness.
    degrader = Degrader(a.level, seed=a.seed)
    # The ball's centre lies ~0.71 r behind its visible surface; for your object use about
    # half its depth extent, or 0 to track the visible surface.
    descriptor = DescriptorConfig(surface_offset=BALL_SURFACE_OFFSET * scene.radius)
    estimator = make_estimator(a.estimator, descriptor=descriptor)
    model = support = None
    if a.model:
        # your object's mesh in its own frame (z up, z = 0 the face it rests on); here the ball
        g = np.random.default_rng(a.seed)
        sphere = g.normal(size=(400, 3))
        sphere = scene.radius * sphere / np.linalg.norm(sphere, axis=1, keepdims=True) + [0, 0, scene.radius]
        model = ObjectModel.from_pieces([sphere], name="ball")
        truth = truth - [0.0, 0.0, scene.radius]  # the object frame's origin: the ball's base
        support = float(truth[2])  # the height of what it rests on (your map, or estimate_support)
    previous: dict = {}
    errors = []
    est = None
    for step in range(a.steps):
        t = step * scene.dt
        observations = []
        for frame in grab_frames(scene, step):
            frame, info = degrader.frame(frame, step)
            if model is not None:
                prior = None if est is None or not est.valid else (*est.position[:2], est.yaw or 0.0)
                m = estimate_pose(frame, model, support, prior)
                if m.valid:
                    m = m.with_position(degrader.jitter(m.position, step, view=frame.view))
                observations.append(m)
                continue
            obs = describe_view(frame, previous.get(frame.view), config=descriptor)
            if obs.valid:
                previous[frame.view] = obs
                obs = obs.with_point(degrader.jitter(obs.point, step, view=frame.view))
            observations.append(obs)
        # Frames can also be passed directly: estimator.update(frames, t) describes them.
        est = estimator.update(observations, t)
        if est.valid:
            errors.append(float(np.linalg.norm(est.position - truth)))
        if step % 10 == 0 or step == a.steps - 1:
            views = " ".join(f"{o.view}:{'ok' if o.valid else '--'}" + ("" if model else f"({o.reliability:.2f})")
                             for o in observations)
            pos = "none" if est.position is None else np.array2string(est.position, precision=3)
            print(f"step {step:3d}  {views}  -> {pos} valid={est.valid} conf={est.confidence:.2f} age={est.age}")
    if errors:
        rmse = float(np.sqrt(np.mean(np.square(errors))))
        how = "model pose fits" if model else "visible-surface points"
        print(f"{a.estimator} at {a.level} ({how}): RMSE {1000 * rmse:.1f} mm over {len(errors)}/{a.steps} valid steps")
    else:
        print(f"{a.estimator} at {a.level}: no valid estimate in {a.steps} steps")
    return 0


if __name__ == "__main__":
    sys.exit(main())
