"""``python -m pgm``: a pointer to the command line, which lives in the top-level ``cli``
package (``pgm`` depends on neither ``models`` nor ``inference``, nor on the app)."""

import sys

print("the command line is the `pgm` console script (or `python -m cli`); e.g. `pgm --help`",
      file=sys.stderr)
raise SystemExit(2)
