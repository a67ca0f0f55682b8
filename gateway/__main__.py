"""``python -m clutch_gateway.gateway``: the same as ``clutch-gateway``."""

import sys

from clutch_gateway.gateway.cli import main

sys.exit(main())
