"""Virtual participants: a model of how a person's face reacts to the agent's moves (docs/experiments.md,
"Virtual participants"), used offline (`earl reproduce --population`, `earl plan`) and live (driving the
synthetic or photo face). numpy and numba only."""

from rig.participants.population import (
    PARAMETERS,
    ParticipantParams,
    Population,
    PopulationError,
    load_population,
    shipped_populations,
)
from rig.participants.virtual import VirtualParticipant, dominant_expression

__all__ = [
    "PARAMETERS",
    "ParticipantParams",
    "Population",
    "PopulationError",
    "VirtualParticipant",
    "dominant_expression",
    "load_population",
    "shipped_populations",
]
