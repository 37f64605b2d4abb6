"""``python -m agiletrack.cli``: the same as the ``agiletrack`` console script."""

from agiletrack.cli import main

main()
