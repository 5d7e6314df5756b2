"""``python -m handtune.cli ...``: the ``handtune`` command (tests and bench scripts run it so)."""

import sys

from . import main

if __name__ == "__main__":
    sys.exit(main())
