"""``python -m fptmpc.cli ...``: the ``fptmpc`` command."""

from fptmpc.cli import main

raise SystemExit(main())
