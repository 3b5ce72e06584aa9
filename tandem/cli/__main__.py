"""`python -m tandem.cli`: the `tandem` console script (how a run starts its own children)."""

import sys

from tandem.cli.main import main

sys.exit(main())
