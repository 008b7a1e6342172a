"""``python -m vservo``: the same as the ``vservo`` command."""

import sys

from vservo.cli import main

sys.exit(main())
