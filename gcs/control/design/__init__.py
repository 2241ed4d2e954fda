"""Control synthesis, run once per design (not per tick): the FRFTC LMI of Theorem 2 (frftc_lmi) and
the paper's printed LMI (paper_lmi) through cvxpy (solver), FLQR (flqr), the Luenberger gain
(luenberger), the regulator equations (regulator), the H-infinity check (hinf), the gain bound, the
design results (designs) and their cache (design_cache). The only cvxpy users of the project."""
