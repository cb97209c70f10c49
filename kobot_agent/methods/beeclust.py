"""BEECLUST (docs/model.md §4; paper §2.1): wait on the cue after meeting a robot, ignore landmarks.

Everything BEECLUST does is the controller's state machine with the hooks' defaults
(``Method``): no landmark use, the wait w = w_max I^2 / (I^2 + c) of Eq. 1 and nothing
learned.  Its section ``controller.beeclust`` also holds the encounter model every
method runs on (what counts as ahead, the escape after a wait).
"""

from __future__ import annotations

from kobot_agent.methods.base import Method
from kobot_agent.params import BeeclustParams


class Beeclust(Method):
    """Cue-based aggregation without landmarks (the paper's baseline)."""

    name = "beeclust"
    params_class = BeeclustParams
