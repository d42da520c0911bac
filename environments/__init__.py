"""Scenes, maps, meshes, the FCL collision world, the distance field, dog routes and scenarios.

Modules (imported on use, so ``import environments`` stays light)::

    from planner.pipeline import load              # registered name or file -> Scenario
    from environments.scene import load as load_file  # scene YAML, ROS map YAML, mesh
    from environments.registry import make, names  # named, versioned scenarios
    from environments.scenario import Scenario     # what all of them return
    from environments.checker import check_scene

    scenario = load("narrow-gap-v0")               # or a scene YAML, a ROS map YAML, a mesh
    world = scenario.scene.world                   # CollisionWorld (python-fcl)
    field = scenario.scene.distance_field(1.5)     # DistanceField2D at the flight altitude
"""
