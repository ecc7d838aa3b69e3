"""``python -m monocloth_warp.cli``: the same as the ``monocloth`` console script."""

import sys

from . import main

sys.exit(main())
