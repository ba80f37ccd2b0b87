"""What decides: leg controllers (exact IK, the learned LLC) that fill the world's slot, and
high-level policies (greedy, the planners, the learned HLC's networks and policy file) with the
safety layer that can wrap any of them. ``policies.load_policy`` is the one way to get a policy
by name."""
