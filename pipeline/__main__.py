"""``python -m pipeline``: the jamrheo command line."""

from pipeline.cli import main

raise SystemExit(main())
