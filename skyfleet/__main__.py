"""`python -m skyfleet …` is the `skyfleet` command."""

import sys

from skyfleet.cli import main

if __name__ == "__main__":
    sys.exit(main())
