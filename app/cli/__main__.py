"""``python -m app.cli``: the console script, as a module."""

from app.cli import main

if __name__ == "__main__":  # walking the package imports this module too
    main()
