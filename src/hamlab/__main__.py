"""``python -m hamlab``: the same command line as ``hamlab``."""

from hamlab.cli import main

if __name__ == "__main__":  # a spawned process (the panel's loop) imports this module too
    main()
