"""The simulation: double-integrator drones, the PX4-style cascade and OSQP trackers, the
disturbances and the closed-loop flight."""
