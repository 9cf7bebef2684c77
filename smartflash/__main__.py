"""`python -m smartflash` runs the command line."""

import sys

from smartflash.cli import main

sys.exit(main())
