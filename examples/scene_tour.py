"""A tour of the DeViGrasp world: every terrain, a few objects, what the cameras see.

Writes, per terrain, an overview picture and the forward and wrist mask/depth/RGB views under
``outputs/scene_tour/<terrain>/``, plus one contact sheet ``outputs/scene_tour/tour.png``.

    python examples/scene_tour.py [--out DIR] [--seed S] [--terrains flat,rough]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # run from a checkout without installing, too

from devigrasp.cli.commands import write_scene_pictures  # noqa: E402
from devigrasp.sim.imaging import label, write_png  # noqa: E402
from devigrasp.sim import TERRAINS, World, WorldConfig  # noqa: E402
from devigrasp.sim.objects import object_library  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=REPO / "outputs" / "scene_tour")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--terrains", type=lambda s: s.split(","), default=list(TERRAINS))
    args = parser.parse_args(argv)

    objects = object_library("seen")
    tiles = []
    for i, terrain in enumerate(args.terrains):
        obj = objects[(7 * i) % len(objects)].name
        with World(WorldConfig(terrain=terrain, object=obj)) as world:
            layout = world.reset(args.seed)
            out = args.out / terrain
            write_scene_pictures(world, out)
            fwd = world.render_view("forward")
            print(f"{terrain:>6}: {obj:<18} table top {layout.table_height:.2f} m at "
                  f"x={layout.table_center[0]:.2f} m; {int(fwd.mask.sum())} target px in the forward view -> {out}")
            overview = cv2.cvtColor(world.render_overview(480, 270), cv2.COLOR_RGB2BGR)
            fwd_rgb = cv2.cvtColor(np.repeat(np.repeat(world.render_view("forward", rgb=True).rgb, 5, 0), 5, 1),
                                   cv2.COLOR_RGB2BGR)
            fwd_rgb = cv2.resize(fwd_rgb, (480, 270))
            tiles.append(np.hstack([label(overview, f"{terrain}: {obj}"), label(fwd_rgb, "forward camera")]))
    sheet = write_png(args.out / "tour.png", np.vstack(tiles))
    print(f"contact sheet: {sheet}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
