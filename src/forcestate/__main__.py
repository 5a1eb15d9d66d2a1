"""``python -m forcestate``: the command-line tool (:func:`forcestate.cli.main`)."""

import sys

from forcestate.cli import main

if __name__ == "__main__":
    sys.exit(main())
