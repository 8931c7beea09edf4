"""``python -m gridcourier.launch``: the ``gridcourier`` command."""

import sys

from gridcourier.launch.main import main

sys.exit(main())
