"""Command line: ``python -m app`` (serve), ``python -m app export``, ``python -m app soak``."""

from app.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
