"""``python -m experiments.generalisation``: see :mod:`experiments.generalisation`."""

import sys

from .cli import main

sys.exit(main())
