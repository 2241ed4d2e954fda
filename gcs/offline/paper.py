"""The paper's printed Table 3 (m^2, T in [20 s, 40 s]), kept as data for side-by-side reports.

Transcribed from the paper's Table 3. One cell is printed as "1.102" in the FRFTC 2&3&6 row
(F2_x) where the neighbouring cells read 1101.8: it is kept as printed and flagged in
``PRINTED_TYPOS``. Nothing here is used by the simulation; it only labels the comparison.
"""

from __future__ import annotations

ENTRY_NAMES: tuple[str, ...] = (
    "L_x", "L_z", "F1_x", "F1_z", "F2_x", "F2_z", "F3_x", "F3_z", "F4_x", "F4_z",
)  # fmt: skip

# (method, scenario) -> (ten entries in ENTRY_NAMES order, ACE)
PAPER_TABLE3: dict[tuple[str, str], tuple[tuple[float, ...], float]] = {
    ("FLQR", "2&5"): ((0.00, 0.00, 1.16, 6.30, 1.17, 6.40, 1.18, 6.47, 1.18, 6.51), 3.04),
    ("FLQR", "1&6"): ((0.00, 0.00, 0.06, 0.34, 0.03, 0.17, 0.03, 0.17, 0.03, 0.17), 0.10),
    ("FLQR", "2&6"): ((0.00, 0.00, 0.56, 2.97, 0.28, 1.49, 0.28, 1.49, 0.28, 1.49), 0.88),
    ("FLQR", "3&6"): ((0.00, 0.00, 238.70, 0.00, 119.41, 0.00, 119.41, 0.00, 119.41, 0.00), 59.69),
    ("FLQR", "1&3&6"): ((0.00, 0.00, 394.56, 0.01, 197.52, 0.01, 197.52, 0.01, 197.52, 0.01), 98.71),
    ("FLQR", "2&3&6"): ((0.00, 0.00, 2737.8, 0.00, 1369.2, 0.00, 1369.2, 0.00, 1369.2, 0.00), 684.55),
    ("FRFTC", "2&5"): ((0.00, 0.00, 4.49, 0.14, 4.57, 0.14, 4.63, 0.14, 4.66, 0.14), 1.89),
    ("FRFTC", "1&6"): ((0.00, 0.00, 0.21, 0.01, 0.10, 0.00, 0.10, 0.00, 0.10, 0.00), 0.05),
    ("FRFTC", "2&6"): ((0.00, 0.00, 2.09, 0.07, 1.05, 0.03, 1.05, 0.03, 1.05, 0.03), 0.54),
    ("FRFTC", "3&6"): ((0.00, 0.00, 192.97, 0.01, 96.63, 0.01, 96.63, 0.01, 96.63, 0.01), 48.29),
    ("FRFTC", "1&3&6"): ((0.00, 0.00, 316.07, 0.01, 158.25, 0.01, 158.25, 0.01, 158.25, 0.01), 79.08),
    ("FRFTC", "2&3&6"): ((0.00, 0.00, 2202.4, 0.00, 1.102, 0.00, 1101.8, 0.00, 1101.8, 0.00), 550.80),
}

PRINTED_TYPOS: dict[tuple[str, str, str], str] = {
    ("FRFTC", "2&3&6", "F2_x"): "printed 1.102; F3_x and F4_x read 1101.8 and the ACE needs ~1101",
}


def paper_row(method: str, scenario: str) -> dict[str, float] | None:
    """The paper's entries and ACE for a row, or None when the paper has no such row."""
    got = PAPER_TABLE3.get((method, scenario))
    if got is None:
        return None
    entries, ace = got
    return {**dict(zip(ENTRY_NAMES, entries, strict=True)), "ACE": ace}
