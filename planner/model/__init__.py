"""The model: the formation (Jacobian, polar decomposition, enclosure), the paper's quintic
schedule, and the C2 trajectories built from knots."""
