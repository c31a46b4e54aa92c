"""`python -m app` is the `fusion` command."""

from app.cli import main

main()
