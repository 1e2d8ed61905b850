"""``python -m graphloc.cli``: the command line (the package noted early signals)."""

import sys

from graphloc.cli import main

sys.exit(main())
