"""``python -m polypose.cli``."""

from . import main

if __name__ == "__main__":  # not on a plain import (a walk over the package imports every module)
    main()
