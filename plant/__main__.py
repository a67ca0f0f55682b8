"""``python -m clutch_gateway.plant``: the same as ``clutch-plant``."""

import sys

from clutch_gateway.plant.cli import main

sys.exit(main())
