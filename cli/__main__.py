"""``python -m cli``: the ``pgm`` command line (:func:`cli.main.main`)."""

from cli.main import main

raise SystemExit(main())
