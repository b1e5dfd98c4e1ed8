"""The continuous grid world (docs/design.md section 2). Importing it registers the Gymnasium env
`EARL/ContinuousGridworld-v0`."""

import gymnasium

ENV_ID = "EARL/ContinuousGridworld-v0"

if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="rig.world.gym_env:ContinuousGridworldEnv")
