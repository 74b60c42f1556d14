"""``python -m hamlab``: the same command line as ``hamlab``, with the same exit status."""

import sys

from hamlab.cli import main

if __name__ == "__main__":  # a spawned process (the panel's loop) imports this module too
    sys.exit(main())
