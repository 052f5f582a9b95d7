"""Helpers shared by the kill-and-resume tests of every experiment."""

import json
from pathlib import Path


def metrics_lines(run: Path) -> int:
    """Lines in ``run``'s metrics.jsonl (0 before it exists)."""
    try:
        return (run / "metrics.jsonl").read_bytes().count(b"\n")
    except FileNotFoundError:
        return 0


def metrics(run: Path) -> list[dict]:
    """The records of ``run``'s metrics.jsonl."""
    return [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
