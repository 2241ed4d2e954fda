"""A scenario and its set-up, one home for the offline simulator, the live service and `gcs compare`:
the scenario file model (config), its runs -- schedule, topologies, formation, gains -- (runs) and its
live plan of timed actions (plan). Pure: numpy, pydantic and the control design, no I/O."""
