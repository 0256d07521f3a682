"""``python -m polypose.cli``."""

from . import main

main()
