"""``python -m plant``: the same as ``clutch-plant``."""

import sys

from plant.cli import main

sys.exit(main())
