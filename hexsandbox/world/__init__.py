"""The kinematic "toy" world (SPEC §2): obstacles, exact clash geometry, the height map, the gait
plan, the leg-controller slot and its closed loop (``track``), the one batched ``step`` and the
rewards. Headless: no web, no learning, no controllers beyond the ``LegController`` protocol."""
