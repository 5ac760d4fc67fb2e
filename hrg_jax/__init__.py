"""hrg-jax: HRG-Net grasp detection in JAX/Flax."""
from hrg_jax.runtime import route_convolutions

route_convolutions()  # before jax starts: the convolution library that is faster on this CPU
