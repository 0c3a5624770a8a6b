"""Small subcommands of the ``devigrasp`` CLI: ``objects`` and ``scene``."""

from __future__ import annotations

import argparse
import json
import types
from pathlib import Path

import numpy as np


# -- devigrasp objects ------------------------------------------------------------------------
def _objects_add(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print the library as JSON")
    parser.add_argument("--split", choices=("seen", "unseen"), help="only this split")


def _objects_main(args: argparse.Namespace) -> int:
    from ..sim.objects import describe_library

    rows = describe_library()
    if args.split:
        rows = [r for r in rows if r["split"] == args.split]
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(f"{'name':<22} {'category':<8} {'split':<7} {'size x×y×z [m]':<20} mass [kg]")
    for r in rows:
        size = "×".join(f"{s:.3f}" for s in r["size_m"])
        print(f"{r['name']:<22} {r['category']:<8} {r['split']:<7} {size:<20} {r['mass_kg']:.3f}")
    print(f"{len(rows)} objects")
    return 0


objects = types.SimpleNamespace(add_arguments=_objects_add, main=_objects_main)


# -- devigrasp scene --------------------------------------------------------------------------
def _scene_add(parser: argparse.ArgumentParser) -> None:
    from ..sim.terrain import TERRAINS

    parser.add_argument("--terrain", default="flat", help=f"one of {', '.join(TERRAINS)} (default flat)")
    parser.add_argument("--object", default=None, help="library object name or a .urdf/.obj/.stl path")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("outputs/scene"))
    parser.add_argument("--gui", action="store_true", help="open the PyBullet window as well")


def write_scene_pictures(world, out: Path, prefix: str = "") -> list[Path]:
    """Overview PNG plus forward/wrist mask, depth and RGB PNGs of the world as it is."""
    from ..sim.imaging import depth_to_bgr, label, mask_to_bgr, write_png

    out = Path(out)
    paths = [write_png(out / f"{prefix}overview.png", world.render_overview(), rgb=True)]
    for view in ("forward", "wrist"):
        img = world.render_view(view, rgb=True)
        paths.append(write_png(out / f"{prefix}{view}_mask.png", label(mask_to_bgr(img.mask), f"{view} mask")))
        paths.append(write_png(out / f"{prefix}{view}_depth.png", label(depth_to_bgr(img.depth), f"{view} depth")))
        paths.append(write_png(out / f"{prefix}{view}_rgb.png", np.repeat(np.repeat(img.rgb, 4, 0), 4, 1), rgb=True))
    return paths


def _scene_main(args: argparse.Namespace) -> int:
    from ..sim import World, WorldConfig

    cfg = WorldConfig(terrain=args.terrain) if args.object is None else WorldConfig(terrain=args.terrain, object=args.object)
    with World(cfg, gui=args.gui) as world:
        layout = world.reset(args.seed)
        paths = write_scene_pictures(world, args.out)
        (args.out / "layout.json").write_text(json.dumps(
            {"terrain": args.terrain, "object": world.object.spec.name, **layout.to_dict()}, indent=2))
        fwd = world.render_view("forward")
    print(f"terrain {args.terrain}, object {world.object.spec.name}, seed {args.seed}: table top "
          f"{layout.table_height:.2f} m at x={layout.table_center[0]:.2f}; target mask "
          f"{int(fwd.mask.sum())} px in the forward view")
    for p in paths:
        print(f"  wrote {p}")
    return 0


scene = types.SimpleNamespace(add_arguments=_scene_add, main=_scene_main)
