# A wall with one 1.6 m gap at x = 6; the dog walks straight through (as narrow-gap-v0).
name: narrow-gap
bounds: {min: [-2.6, -4.0, 0.0], max: [14.6, 4.0, 3.0]}
obstacles:
  - {type: box, center: [6.0, -2.9, 1.5], size: [1.0, 4.2, 3.0]}
  - {type: box, center: [6.0, 2.9, 1.5], size: [1.0, 4.2, 3.0]}
quadruped:
  waypoints: [[0.0, 0.0], [12.0, 0.0]]
  speed: 0.3
