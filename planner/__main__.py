"""``python -m planner``: the same as the ``plan-from-map`` command."""

from planner.cli import main

raise SystemExit(main())
