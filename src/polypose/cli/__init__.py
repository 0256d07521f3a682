"""``polypose`` command line: thin commands over library functions.

Errors caused by the input (``PolyposeError``) print one line naming the file and the fix, exit code 2.

One module per group of commands; each registers its commands on :data:`.common.app` when imported, in the order
``polypose --help`` lists them: :mod:`.inputs` (version, info, models, data, convert-calibration),
:mod:`.pipeline` (triangulate, detect, reconstruct, report, export, kinematics, view, batch), :mod:`.sync`,
:mod:`.calibrate`,
:mod:`.edit`, :mod:`.evaluate` (sim, eval), :mod:`.active`, :mod:`.demo`.
"""

from __future__ import annotations

import inspect
import sys

import typer

from ..errors import PolyposeError
from .common import app

# The commands register themselves on import; the order of these imports is their order in --help.
# isort: off
from . import inputs  # noqa: F401
from . import pipeline  # noqa: F401
from . import sync  # noqa: F401
from . import calibrate  # noqa: F401
from . import edit  # noqa: F401
from . import evaluate  # noqa: F401
from . import active  # noqa: F401
from . import demo  # noqa: F401
# isort: on

__all__ = ["app", "main"]


def _unwrap_help(group: typer.Typer) -> None:
    """Each command's help as paragraphs of one line each, for rich to wrap to the terminal.

    The docstrings' own line breaks (at 120 columns) would break sentences in the middle on a narrower terminal.
    """
    for info in group.registered_commands:
        doc = info.help or (info.callback.__doc__ if info.callback is not None else None)
        if doc:
            info.help = "\n\n".join(" ".join(p.split("\n")) for p in inspect.cleandoc(doc).split("\n\n"))
    for sub in group.registered_groups:
        if sub.typer_instance is not None:
            _unwrap_help(sub.typer_instance)


_unwrap_help(app)


def main() -> None:
    """Entry point: run the app, turning user errors into one line and exit code 2."""
    try:
        app()
    except (PolyposeError, ValueError) as exc:  # ValueError: a bad option value met a library argument check
        print(f"polypose: error: {exc}", file=sys.stderr)
        sys.exit(2)
