"""`python -m agilepe` runs the `agilepe` command."""

import sys

try:
    from agilepe.cli import main
except KeyboardInterrupt:  # Ctrl-C while the first modules load
    print("\ninterrupted", file=sys.stderr)
    sys.exit(130)

sys.exit(main())
