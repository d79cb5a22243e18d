"""``python -m crankpress``: the same as the ``crankpress`` command."""

from crankpress.cli import main

raise SystemExit(main())
