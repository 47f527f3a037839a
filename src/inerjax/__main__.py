"""``python -m inerjax``: the command line of :mod:`inerjax.cli`."""

from inerjax.cli import main

raise SystemExit(main())
