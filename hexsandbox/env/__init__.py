"""The navigation task as Gymnasium environments (``hexsandbox/HexapodNav-v0``): see
:mod:`hexsandbox.env.nav` for the spaces, rewards and episodes, and :mod:`hexsandbox.env.wrappers`
for the foothold-correction action wrapper."""

from hexsandbox.env.nav import EnvConfig, HexapodNavEnv, HexapodNavVectorEnv, NavCore
from hexsandbox.env.wrappers import FootholdCorrectionWrapper

__all__ = ["EnvConfig", "FootholdCorrectionWrapper", "HexapodNavEnv", "HexapodNavVectorEnv", "NavCore"]
