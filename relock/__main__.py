"""``python -m relock``: see ``relock.cli``."""

import sys

from relock.cli import main

sys.exit(main())
