"""The optimisers: the planning problem, its CasADi transcription (NLP), the receding-horizon
MPC, the passability limits, the baselines (paper, fixed-theta) and the OMPL peer."""
