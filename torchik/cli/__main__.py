"""``python -m torchik.cli``: the ``torchik`` console script."""

import sys

from torchik.cli import main

sys.exit(main())
