"""MJX simulator of closed-loop eye-in-hand grasps with a Franka Panda (issue 6, paper §III-C)."""
