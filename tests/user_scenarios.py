"""User scenarios defined outside the package (tests/ is on sys.path: conftest.py), as a user's
own module would: imported by the tests that train on them from Python and through
``--scenario user_scenarios:NAME``; never imported by the processes that resume, evaluate or
report those runs (they rebuild the scenario from the run's config.json)."""

from __future__ import annotations

import m2td3
from m2td3.scenarios import Parameter, Scenario

#: 2-D: a body's mass and a geom's friction that no built-in scenario makes uncertain.
HOPPER_LEG_FOOT = Scenario(
    "UserHopperLegFoot",
    "Hopper-v5",
    (
        Parameter("leg mass", "mass", "leg", 1.0, 5.0),
        Parameter("foot friction", "friction", "foot_geom", 0.5, 3.0),
    ),
)
m2td3.register_scenario(HOPPER_LEG_FOOT)

#: 4-D: beyond the paper's dimensions (the budget and the planner's rule for d >= 4).
HOPPER_FOUR = Scenario(
    "UserHopper4",
    "Hopper-v5",
    (
        Parameter("torso mass", "mass", "torso", 1.0, 5.0),
        Parameter("thigh mass", "mass", "thigh", 1.0, 5.0),
        Parameter("leg mass", "mass", "leg", 1.0, 5.0),
        Parameter("foot mass", "mass", "foot", 1.0, 5.0),
    ),
)

#: 1-D with a budget of its own: a sweep's job at full budget stays tiny (1,000 steps).
HOPPER_LEG_SMALL = Scenario(
    "UserHopperLeg",
    "Hopper-v5",
    (Parameter("leg mass", "mass", "leg", 1.0, 5.0),),
    budget=1_000,
)
