"""``python -m onboard``: the same as the ``onboard`` command."""

import sys

from onboard.runtime.cli import main

sys.exit(main())
