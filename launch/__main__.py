"""``python -m gridcourier.launch``: the ``gridcourier`` command."""

import sys

from gridcourier.launch.main import main

if __name__ == "__main__":  # a spawned worker process imports this module too, and must not run it
    sys.exit(main())
