"""``python -m devigrasp.grasps``: compute, cache and plot an object's grasp candidates."""

import sys

from .cli import main

sys.exit(main())
