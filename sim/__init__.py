"""MJX simulator of closed-loop eye-in-hand grasps with a Franka Panda (issue 6, paper §III-C).

Modules: robot (Panda MJCF from the MDH table, MDH forward kinematics), env (scene, per-env
randomisation -> batched mjx.Model + in_axes, pure reset/physics step, success), oracle (the
labeller's grasp of an object, whether the hand can hold a kind), controller
(DLS IK, Cartesian servo, plans: oracle, merge latest/most reliable), perception (a viewpoint
-> plan: the oracle's here, the network's in camera), camera (mjx.ray depth, training
preprocessing, network -> world plan, follow/entropy viewpoint rules), handling (objects moved
by a hand or a conveyor, the arm reset, parking), tasks (one module per task of paper §IV
behind a registry: grasp, clear), rollout (one jit: vmap(envs) x scan(attempts) x scan(views x
control) x scan(physics), sharded over local devices), native (the same episodes on
mujoco.rollout), sweep (CLI, SweepConfig), stats (Wilson intervals), render (--render videos).

Limits, stated plainly:
- Every env of a batch holds cfg.num_objects objects of the slots' kinds (one mjx.Model
  structure per batch: slot k the same kind in every env); sizes, poses and friction come per
  env from hrg_jax.world.scenes. Mesh-based kinds (prism, wedge, and the irregular kinds but U) are
  not simulated: MJX fixes mesh vertices when the model goes to the device.
- Link inertias are approximate (published identification values, diagonal only).
- --viewpoint entropy is a simplified active-perception rule: the descent steers toward the
  centroid of high-quality, low-entropy Q, not Multi-View Picking's information-gain search.
- The native path's compile time is not separated from its run time in sweep summaries.
"""
