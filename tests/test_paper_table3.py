"""The ACE definition checked against the paper's own printed rows, and the comparison report."""

import pytest

from gcs.offline.paper import ENTRY_NAMES, PAPER_TABLE3, PRINTED_TYPOS
from gcs.offline.table3 import to_comparison_markdown


@pytest.mark.parametrize("key", sorted(PAPER_TABLE3))
def test_paper_ace_is_the_mean_of_its_ten_entries(key: tuple[str, str]) -> None:
    """Table 3's ACE column is the mean of the 2N = 10 x/z entries (leader included), not eq. (39)'s
    1/N sum over UAVs of ||e_i||^2 (that would be twice as large)."""
    entries, ace = PAPER_TABLE3[key]
    if any(k[:2] == key for k in PRINTED_TYPOS):
        entries = tuple(1101.8 if v == 1.102 else v for v in entries)
    assert len(entries) == len(ENTRY_NAMES)
    # entries are printed with 2 decimals (or 4-5 significant digits): allow that rounding
    assert sum(entries) / len(entries) == pytest.approx(ace, abs=0.011, rel=2e-4)
    assert sum(entries) / (len(entries) // 2) != pytest.approx(ace, rel=0.05)


def test_comparison_report_puts_each_row_next_to_the_papers() -> None:
    rows = [
        {
            "method": "FRFTC",
            "scenario": "1&6",
            "entries": dict.fromkeys(ENTRY_NAMES, 0.5),
            "ace": 0.5,
            "l2": "integral",
            "window_s": [20.0, 40.0],
        }
    ]
    md = to_comparison_markdown(rows)
    lines = [ln for ln in md.splitlines() if ln.startswith("| FRFTC | 1&6")]
    assert [ln.split(" | ")[2] for ln in lines] == ["paper", "ours"]
    assert "0.05 |" in lines[0] and "**0.50**" in lines[1]
