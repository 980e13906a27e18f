"""``python -m seiko_teleop.web``: the browser UI (see :mod:`seiko_teleop.web.app`)."""

import sys

from seiko_teleop.web.app import main

sys.exit(main())
