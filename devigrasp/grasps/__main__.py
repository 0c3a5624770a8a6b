"""``python -m devigrasp.grasps``: compute, cache and plot an object's grasp candidates."""

import sys

from .candidates import main

sys.exit(main())
