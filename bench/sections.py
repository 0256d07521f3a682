"""Sections of a RESULTS file that separate bench scripts own.

A section starts at its marker line (``<!-- bench_NAME.py -->``) and runs to the next marker or the end of the file.
A script that rewrites the whole file keeps the marked sections (:func:`marked_sections`); a script that owns a
section replaces just that one (:func:`write_section`), the others staying where they are.
"""

from __future__ import annotations

import re
from pathlib import Path

_MARKER = re.compile(r"^<!-- bench_[a-z_]+\.py -->$", re.MULTILINE)


def _split(text: str) -> tuple[str, dict[str, str]]:
    """The text before the first marker, and each marked section by its marker (in file order)."""
    starts = [m.start() for m in _MARKER.finditer(text)]
    head = text[: starts[0]] if starts else text
    sections = {}
    for i, s in enumerate(starts):
        body = text[s: starts[i + 1] if i + 1 < len(starts) else len(text)]
        sections[body.split("\n", 1)[0]] = body.rstrip("\n") + "\n"
    return head.rstrip("\n"), sections


def marked_sections(path: Path) -> str:
    """The marked sections of ``path`` (empty when it has none or does not exist), to append to a rewrite."""
    if not path.is_file():
        return ""
    sections = _split(path.read_text())[1]
    return "".join("\n" + s for s in sections.values())


def write_section(path: Path, marker: str, section: str) -> None:
    """Put ``section`` (starting with ``marker``'s line) in ``path``: in its place when there, else at the end."""
    if not section.startswith(marker):
        raise ValueError(f"the section must start with its marker {marker!r}")
    head, sections = _split(path.read_text() if path.is_file() else "")
    sections[marker] = section.rstrip("\n") + "\n"
    path.write_text((head + "\n\n" if head else "") + "\n".join(sections.values()))


def publish(section: str, marker: str, path: Path | None) -> None:
    """Print ``section`` and, given a ``path``, put it there (:func:`write_section`)."""
    print(section)
    if path is not None:
        write_section(path, marker, section)
