"""``python -m lazyrl`` runs the command-line interface."""

from lazyrl.cli import main

raise SystemExit(main())
