"""hexsandbox: a parallel-legged hexapod that learns to walk to targets through obstacles.

See the documentation's architecture page (``docs/architecture.md``) for where each part lives.
Importing ``hexsandbox`` registers the Gymnasium environment ``hexsandbox/HexapodNav-v0``, with a
vector entry point, so that ``gym.make_vec(..., vectorization_mode="vector_entry_point")`` gives the
native batched env. The entry points are strings: nothing of the package is imported until an env
is made.
"""

import gymnasium as gym

__version__ = "0.1.0"

ENV_ID = "hexsandbox/HexapodNav-v0"

if ENV_ID not in gym.registry:
    gym.register(
        id=ENV_ID,
        entry_point="hexsandbox.env.nav:HexapodNavEnv",
        vector_entry_point="hexsandbox.env.nav:HexapodNavVectorEnv",
    )
