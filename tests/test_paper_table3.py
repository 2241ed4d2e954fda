"""The ACE definition (gcs.control.ace) checked against the paper's own printed rows, and the report."""

import numpy as np
import pytest

from gcs.control.ace import ace_value
from gcs.offline.paper import ENTRY_NAMES, PAPER_TABLE3, PRINTED_TYPOS
from gcs.offline.table3 import to_comparison_markdown


def _printed_entries(key: tuple[str, str]) -> np.ndarray:
    """The row's ten printed entries as (vehicles, {x, z}); the flagged misprint (1.102 among
    1101.8s) replaced by its neighbours' value."""
    entries = list(PAPER_TABLE3[key][0])
    for (method, scenario, name), _why in PRINTED_TYPOS.items():
        if (method, scenario) == key:
            i = ENTRY_NAMES.index(name)
            entries[i] = entries[i + 2]  # the next follower's same axis: 1101.8
    assert len(entries) == len(ENTRY_NAMES) == 10
    return np.array(entries).reshape(5, 2)


@pytest.mark.parametrize("key", sorted(PAPER_TABLE3))
def test_ace_value_reproduces_the_papers_ace_column(key: tuple[str, str]) -> None:
    """gcs.control.ace.ace_value on the paper's printed entries gives its printed ACE: the mean of the
    2N = 10 x/z entries (leader included), not eq. (39)'s 1/N sum over UAVs of ||e_i||^2 (twice as
    large). Entries are printed with 2 decimals (or 4-5 significant digits): that rounding is allowed."""
    printed_ace = PAPER_TABLE3[key][1]
    e = _printed_entries(key)
    assert float(ace_value(e)) == pytest.approx(printed_ace, abs=0.011, rel=2e-4)
    per_uav_sum = float(np.mean(e.sum(axis=-1)))  # eq. (39) read literally: 1/N sum_i ||e_i||^2
    assert per_uav_sum == pytest.approx(2 * float(ace_value(e)))
    assert per_uav_sum != pytest.approx(printed_ace, rel=0.05)
    # the batch form (rows stacked) gives the same column
    stacked = np.stack([_printed_entries(k) for k in sorted(PAPER_TABLE3)])
    assert float(ace_value(stacked)[sorted(PAPER_TABLE3).index(key)]) == pytest.approx(float(ace_value(e)))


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
