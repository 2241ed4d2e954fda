"""The paper's Fig. 15 formation security schema as a pure state machine (no I/O, time injected).

* :mod:`.types`: inputs (:class:`VehicleObs`, :class:`TickObs`), actions, :class:`Decision`;
* :mod:`.config`: :class:`SecurityConfig`;
* :mod:`.rewiring`: the graph with nodes removed and rewired (``bridge`` / ``nearest``), coverage;
* :mod:`.schema`: :class:`SecuritySchema`, called once per control tick: its state queries and the
  tick's rule pass (ACE rule included); it owns a :class:`~.state.SchemaState` the rule modules share;
* :mod:`.state`: that state, the regraph-and-coverage step and the decision builder;
* :mod:`.outage`: the common-mode outage (rule 0);
* :mod:`.recovery`: mode facts, link loss and return, the staged rejoin, the leader's return;
* :mod:`.commands`: the operator commands and gain reports behind the schema's methods;
* :mod:`.checks`: input checks of times and intervals.
"""

from .config import SecurityConfig
from .rewiring import RULES, Rewired, covered, covering_interval, rewire, same_graph, sparser
from .schema import SecuritySchema
from .types import (
    Action,
    CommandMode,
    Decision,
    DecisionKind,
    Reset,
    ResyncReference,
    Resynthesize,
    SecurityCommandError,
    SecurityConfigError,
    SecurityInputError,
    Status,
    TickObs,
    UseVirtualLeader,
    VehicleObs,
)

__all__ = [
    "RULES",
    "Action",
    "CommandMode",
    "Decision",
    "DecisionKind",
    "Reset",
    "ResyncReference",
    "Resynthesize",
    "Rewired",
    "SecurityCommandError",
    "SecurityConfig",
    "SecurityConfigError",
    "SecurityInputError",
    "SecuritySchema",
    "Status",
    "TickObs",
    "UseVirtualLeader",
    "VehicleObs",
    "covered",
    "covering_interval",
    "rewire",
    "same_graph",
    "sparser",
]
