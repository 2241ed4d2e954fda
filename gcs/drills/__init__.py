"""``gcs drills run``: the drill matrix as a product feature (issue 13, item 10).

Each drill of a matrix TOML (:mod:`gcs.drills.matrix`, shipped: ``default.toml``) flies a fresh
formation of its own -- ``vehicle-sim`` and ``gcs serve`` as subprocesses on free loopback ports
(:mod:`gcs.drills.harness`, its processes in :mod:`gcs.drills.procs`) -- carries the drill out from
outside (fleet control port, signals, MAVLink through the forwarding port, commands over Zenoh),
records what an operator can see (:mod:`gcs.drills.observer`), and
judges it against the expectations written in the matrix (:mod:`gcs.drills.measure`, pure).
:mod:`gcs.drills.report` writes report.json, report.md and one figure per drill.
"""
