"""hrg-jax: HRG-Net grasp detection in JAX/Flax."""
