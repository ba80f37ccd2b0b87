"""hexsandbox: a parallel-legged hexapod that learns to walk to targets through obstacles.

See ARCHITECTURE.md for where each part lives. Importing ``hexsandbox.env`` registers the
Gymnasium environment ``hexsandbox/HexapodNav-v0``.
"""

__version__ = "0.1.0"
