"""``python -m pgm``: the command line (which lives in the top-level ``cli`` package, so that
``pgm`` itself depends on neither ``models`` nor ``inference``)."""

from cli.main import main

raise SystemExit(main())
