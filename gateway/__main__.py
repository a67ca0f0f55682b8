"""``python -m gateway``: the same as ``clutch-gateway``."""

import sys

from gateway.cli import main

sys.exit(main())
