"""The scene world shared by the built-in dataset (hrg_jax.data.synthetic) and the simulator (sim).

Layers, each importing only those below it:
  geometry    convex parts, quaternions, hulls, extents, boundary points
  config      object kinds and SceneConfig, the ranges of a random scene
  primitives, shapes, labeller
              primitive objects with analytic grasps; irregular objects and user meshes;
              the geometric grasp labeller for any union of convex parts
  scenes      objects of any kind and seeded tabletop scenes
  grasps, mjcf
              a scene's collision-free gripper grasps; a scene as MuJoCo MJCF
  camera      pinhole and look-at cameras (MuJoCo conventions)
Nothing here imports hrg_jax.data, sim or the training code.
"""
