"""Command line: ``python -m app`` (serve), ``python -m app export``, ``python -m app soak``."""

from app.cli import main

raise SystemExit(main())
