"""`python -m agilepe` runs the `agilepe` command."""

import sys

from agilepe.cli import main

sys.exit(main())
