"""What a report says, independent of its format: sections of text, tables and
figures, rendered by :mod:`.markdown` (``report.md``) and :mod:`.html`
(``index.html``)."""

from __future__ import annotations

import dataclasses
import math
from typing import Any


@dataclasses.dataclass
class Figure:
    """One image file of the report (PNG or GIF) and what it shows."""

    file: str  # relative to the report directory
    caption: str


@dataclasses.dataclass
class Table:
    """A table of already formatted cells."""

    header: list[str]
    rows: list[list[str]]
    title: str = ""
    note: str = ""


@dataclasses.dataclass
class Section:
    """A titled part of a report."""

    title: str
    text: str = ""
    tables: list[Table] = dataclasses.field(default_factory=list)
    figures: list[Figure] = dataclasses.field(default_factory=list)
    links: list[tuple[str, str]] = dataclasses.field(default_factory=list)


@dataclasses.dataclass
class Document:
    """A whole report: a title, an opening paragraph and sections."""

    title: str
    intro: str
    sections: list[Section]


def fmt(value: Any) -> str:
    """A summary value as a table cell: 4 significant digits, ``–`` for none."""
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return "–"
        return f"{value:.4g}"
    if isinstance(value, list | tuple):
        return ", ".join(fmt(v) for v in value)
    return str(value)
