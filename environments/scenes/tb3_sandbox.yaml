# The TurtleBot3 sandbox of Nav2's example maps (a real SLAM map): a hexagonal arena with a
# 3 x 3 grid of pillars. Its walls and pillars are low, extruded here to 1.0 m, so the team
# (at z_d = 1.5 m, spheres down to 1.25 m) flies over them while the dog threads between the
# pillars on the ground.
name: tb3-sandbox
bounds: {min: [-4.0, -3.5, 0.0], max: [4.0, 3.5, 2.5]}
obstacles:
  - {type: occupancy_grid, file: maps/tb3_sandbox.yaml, height: 1.0, unknown: occupied}
quadruped:
  start: [-2.2, 0.0]
  goal: [2.0, -0.55]
  speed: 0.3
