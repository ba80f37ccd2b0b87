"""What every high-level policy is: observations (and, for baselines that plan on the map, the
world state) in, actions out. Learned policies ignore the state."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from hexsandbox.world.step import WorldState


class Policy(Protocol):
    name: str

    def act(self, obs: np.ndarray, state: WorldState | None = None) -> np.ndarray:
        """Actions ``(N, 6)`` in [-1, 1] for observations ``(N, 1759)``."""
        ...
