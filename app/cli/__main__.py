"""``python -m app.cli``: the console script, as a module."""

from app.cli import main

main()
