"""`python -m sitl`: one vehicle (--instance) or a launcher for N (--vehicles)."""

import sys

from sitl.cli import main

sys.exit(main())
