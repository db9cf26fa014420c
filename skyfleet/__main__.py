"""`python -m skyfleet …` is the `skyfleet` command."""

import sys

from skyfleet.cli import main

sys.exit(main())
