"""``polypose`` command line: thin commands over library functions.

Errors caused by the input (``PolyposeError``) print one line naming the file and the fix, exit code 2.

One module per group of commands; each registers its commands on :data:`.common.app` when imported, in the order
``polypose --help`` lists them: :mod:`.inputs` (version, info, models, data, convert-calibration),
:mod:`.pipeline` (triangulate, detect, reconstruct, report, export, kinematics, view, batch), :mod:`.calibrate`,
:mod:`.edit`, :mod:`.evaluate` (sim, eval), :mod:`.active`, :mod:`.demo`.
"""

from __future__ import annotations

import sys

from ..errors import PolyposeError
from .common import app

# The commands register themselves on import; the order of these imports is their order in --help.
# isort: off
from . import inputs  # noqa: F401
from . import pipeline  # noqa: F401
from . import calibrate  # noqa: F401
from . import edit  # noqa: F401
from . import evaluate  # noqa: F401
from . import active  # noqa: F401
from . import demo  # noqa: F401
# isort: on

__all__ = ["app", "main"]


def main() -> None:
    """Entry point: run the app, turning user errors into one line and exit code 2."""
    try:
        app()
    except (PolyposeError, ValueError) as exc:  # ValueError: a bad option value met a library argument check
        print(f"polypose: error: {exc}", file=sys.stderr)
        sys.exit(2)
