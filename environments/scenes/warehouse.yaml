# Every obstacle kind of the scene format in one small hall: a rotated crate, a round column,
# an L-shaped shelf (prism) and a wall mesh with a door. The dog's route bends around them.
name: warehouse
bounds: {min: [-3.0, -4.0, 0.0], max: [16.0, 5.0, 3.0]}
obstacles:
  - {type: box, center: [3.0, 2.8, 1.0], size: [1.2, 0.8, 2.0], yaw: 0.4}
  - {type: cylinder, center: [3.5, -2.6, 1.5], radius: 0.3, height: 3.0}
  - {type: prism, polygon: [[9.0, 2.2], [12.0, 2.2], [12.0, 4.5], [11.4, 4.5], [11.4, 2.8], [9.0, 2.8]], z: [0.0, 2.2]}
  - {type: mesh, file: doorway.stl, translation: [1.0, 0.0, 0.0]}
quadruped:
  waypoints: [[0.0, 0.0], [5.0, 0.0], [9.0, 0.0], [13.0, -1.0]]
  speed: 0.3
  corner_radius: 1.0
team:
  clearance: 0.1
