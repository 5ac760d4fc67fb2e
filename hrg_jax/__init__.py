"""hrg-jax: HRG-Net grasp detection in JAX/Flax.

Importing the package changes nothing in the process: the command lines set their XLA flags in
their entry points, and a library user gets the same with ``hrg_jax.runtime.configure_xla()``
before the first jax computation.
"""
