"""``python -m app.cli``: the ``qtree-planner`` command."""

from app.cli import main

main()
