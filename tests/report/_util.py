"""Helpers of the report tests: images and the tables of report.md."""

from pathlib import Path

import numpy as np
from PIL import Image

# Saturated pixels (max − min channel above this) are drawn data: lines, maps,
# nodes, markers. An empty set of axes (black frame, grey text) has none.
SATURATION = 60


def image_stats(path: Path) -> tuple[str, tuple[int, int], float, int]:
    """(format, size, grey-level standard deviation, saturated pixel count)."""
    with Image.open(path) as img:
        fmt, size = img.format, img.size
        rgb = np.asarray(img.convert("RGB"), np.float64)
    grey = rgb.mean(-1)
    saturated = int(((rgb.max(-1) - rgb.min(-1)) > SATURATION).sum())
    return fmt, size, float(grey.std()), saturated


def markdown_rows(text: str) -> dict[str, list[list[str]]]:
    """First cell → the rows that start with it, over every table of a report.md."""
    rows: dict[str, list[list[str]]] = {}
    for line in text.splitlines():
        if line.startswith("| ") and not line.startswith("|---"):
            cells = [c.strip() for c in line.strip().strip("|").split(" | ")]
            rows.setdefault(cells[0], []).append(cells)
    return rows


def cell_matches(cell: str, value) -> bool:
    """Whether a table cell shows ``value`` (4 significant digits, – for none)."""
    if value is None:
        return cell == "–"
    if isinstance(value, bool):
        return cell == ("yes" if value else "no")
    if isinstance(value, int):
        return cell == str(value)
    if isinstance(value, float):
        return np.isclose(float(cell), value, rtol=5e-4, atol=0.0) or (
            value == 0.0 and float(cell) == 0.0)
    return cell == str(value)
