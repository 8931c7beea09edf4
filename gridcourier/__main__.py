"""``python -m gridcourier``."""

import sys

from gridcourier.cli import main

sys.exit(main())
