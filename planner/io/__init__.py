"""Input and output: the plan folder, figures, animation and the flight-stack exports."""
