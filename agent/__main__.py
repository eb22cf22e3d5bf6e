"""`python -m agent` is the same as the `owmm` command."""

from agent.cli import main

raise SystemExit(main())
