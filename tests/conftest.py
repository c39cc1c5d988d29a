"""Settings for the whole suite."""
import jax

# Runs compared to 1e-5 (seeds alone against seeds together, one device against two, a seed
# against itself) need full float32 matrix products: on a GPU, JAX's default precision may use
# TF32, which would break them. On a CPU this changes nothing.
jax.config.update("jax_default_matmul_precision", "highest")
