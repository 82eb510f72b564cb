"""``python -m safin``: the same entry point as the ``safin`` command."""

from safin.cli import main

raise SystemExit(main())
