"""``python -m devigrasp.cli``: the ``devigrasp`` command."""

import sys

from . import main

sys.exit(main())
