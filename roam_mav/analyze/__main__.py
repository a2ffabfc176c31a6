"""``python -m roam_mav.analyze FLIGHT ...`` - the same as ``roam-mav analyze``."""

import sys

from . import main

sys.exit(main())
