"""``python -m tools.cli`` is ``wsan``."""

import sys

from tools.cli import main

sys.exit(main())
