# The depot hall of Nav2's example maps (a real SLAM map), walls extruded to 2.5 m.
# The dog crosses the hall between the pillar rows, where a contracted team fits.
name: depot
bounds: {min: [0.0, 0.0, 0.0], max: [30.2, 15.35, 2.5]}
obstacles:
  - {type: occupancy_grid, file: maps/depot.yaml, height: 2.5, unknown: occupied}
quadruped:
  start: [2.0, 7.5]
  goal: [27.5, 9.0]
  speed: 0.3
