"""``python -m wsan_nav.tools.cli`` is ``wsan``."""

import sys

from wsan_nav.tools.cli import main

sys.exit(main())
