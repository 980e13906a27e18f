"""``python -m web``: the browser UI (see :mod:`web.app`)."""

import sys

from web.app import main

sys.exit(main())
