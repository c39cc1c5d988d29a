"""Settings for the whole suite."""
import jax
import pytest

# Runs compared to 1e-5 (seeds alone against seeds together, one device against two, a seed
# against itself) need full float32 matrix products: on a GPU, JAX's default precision may use
# TF32, which would break them. On a CPU this changes nothing.
jax.config.update("jax_default_matmul_precision", "highest")


@pytest.fixture(autouse=True)
def optimised(request):
    """`make test` turns XLA's optimisations off (JAX_DISABLE_MOST_OPTIMIZATIONS=1): most tests
    compile far more than they run. A test marked `optimised` runs long enough to gain from them,
    so it gets them back (the timings: benchmarks/results/settings_history.txt)."""
    if request.node.get_closest_marker("optimised") is None:
        yield
        return
    before = jax.config.read("jax_disable_most_optimizations")
    jax.config.update("jax_disable_most_optimizations", False)
    yield
    jax.config.update("jax_disable_most_optimizations", before)
