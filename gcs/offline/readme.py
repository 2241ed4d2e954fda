"""README.md's Table 3, generated from a fresh run so that it cannot drift from what the code computes.

The table sits between two markers in README.md::

    <!-- table3:begin -->
    | Method | Scenario | source | ... |
    <!-- table3:end -->

``python -m gcs.offline.readme`` prints the block a fresh run gives; ``--check`` exits 1 when
README.md's block differs (0 when it is current); ``--write`` rewrites the block in place and
touches nothing else. ``tests/test_reports_tables.py`` runs the check on every test run.
Exit 2: README.md unreadable or without exactly one pair of markers.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from gcs.offline.table3 import comparison_table, entry_names, run_table3

BEGIN = "<!-- table3:begin -->"
END = "<!-- table3:end -->"
README = Path(__file__).resolve().parent.parent.parent / "README.md"
WRITE_HINT = "`python -m gcs.offline.readme --write` to regenerate it"


class MarkerError(ValueError):
    """README.md has no (or more than one) ``table3:begin`` / ``table3:end`` pair."""


def render_block(rows: Sequence[dict[str, Any]]) -> str:
    """The text between the markers (newline-framed) for these Table 3 rows."""
    return "\n" + comparison_table(rows)


def exact_values(rows: Sequence[dict[str, Any]]) -> list[float]:
    """The unrounded numbers of :func:`render_block`, in the order they are printed."""
    from gcs.offline.paper import paper_row

    names = entry_names(rows)
    out: list[float] = []
    for r in rows:
        paper = paper_row(r["method"], r["scenario"])
        if paper is not None:
            out += [paper[n] for n in names] + [paper["ACE"]]
        out += [r["entries"][n] for n in names] + [r["ace"]]
    return out


def _span(text: str) -> tuple[int, int]:
    if text.count(BEGIN) != 1 or text.count(END) != 1:
        raise MarkerError(f"expected exactly one {BEGIN} ... {END} pair")
    start = text.index(BEGIN) + len(BEGIN)
    end = text.index(END)
    if end < start:
        raise MarkerError(f"{END} comes before {BEGIN}")
    return start, end


def extract_block(text: str) -> str:
    start, end = _span(text)
    return text[start:end]


def replace_block(text: str, block: str) -> str:
    start, end = _span(text)
    return text[:start] + block + text[end:]


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m gcs.offline.readme", description=__doc__.splitlines()[0])
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--check", action="store_true", help="exit 1 if README.md's block is not a fresh run's")
    mode.add_argument("--write", action="store_true", help="rewrite README.md's block from a fresh run")
    p.add_argument("--readme", type=Path, default=README, help=f"the file (default {README})")
    args = p.parse_args(argv)
    block = render_block(run_table3()[1])
    if not (args.check or args.write):
        sys.stdout.write(block)
        return 0
    try:
        text = args.readme.read_text(encoding="utf-8")
        current = extract_block(text)
    except (OSError, MarkerError) as exc:
        print(f"readme: error: {args.readme}: {exc}", file=sys.stderr)
        return 2
    if args.check:
        if current != block:
            print(f"readme: {args.readme}: Table 3 differs from a fresh run; {WRITE_HINT}", file=sys.stderr)
            return 1
        return 0
    if current != block:
        args.readme.write_text(replace_block(text, block), encoding="utf-8")
        print(f"readme: rewrote the Table 3 block of {args.readme}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
