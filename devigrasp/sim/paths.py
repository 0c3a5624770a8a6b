"""Where DeViGrasp finds its shipped assets and keeps its generated cache.

- ``ASSETS_DIR``: small data shipped with the repository (object recipes, cached grasp
  candidates, terrain configs).
- ``cache_dir()``: generated artefacts (prepared URDFs, object meshes and collision
  hulls). ``$DEVIGRASP_CACHE`` overrides the default ``~/.cache/devigrasp``. Everything in
  it can be deleted at any time; it is rebuilt deterministically on the next use.
"""

from __future__ import annotations

import os
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parents[1]
REPO_DIR = PACKAGE_DIR.parent
ASSETS_DIR = REPO_DIR / "assets"


def cache_dir(*parts: str) -> Path:
    """Return (and create) a folder under the DeViGrasp cache, e.g. ``cache_dir("objects")``."""
    root = Path(os.environ.get("DEVIGRASP_CACHE", Path.home() / ".cache" / "devigrasp"))
    path = root.joinpath(*parts)
    path.mkdir(parents=True, exist_ok=True)
    return path
