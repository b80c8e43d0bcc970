"""`python -m console` is the same as the `pick-console` command."""

from console.cli import main

raise SystemExit(main())
