"""``python -m recon.core.cli``: the ``recon`` command (torchrun starts its processes so)."""

import sys

from . import main

sys.exit(main())
