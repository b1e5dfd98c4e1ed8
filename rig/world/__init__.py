"""The continuous grid world (docs/design.md section 2), and the scripted observer who watches it
(`scripted_observer`, section 4: below the agent, the experiment and recognition, which all use it).
Importing it registers the Gymnasium env `EARL/ContinuousGridworld-v0`."""

import gymnasium

ENV_ID = "EARL/ContinuousGridworld-v0"

if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="rig.world.gym_env:ContinuousGridworldEnv")
