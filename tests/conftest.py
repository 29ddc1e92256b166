import jax
import pytest

jax.config.update("jax_numpy_rank_promotion", "raise")


@pytest.fixture
def x64():
    """Runs a test with float64 enabled (the float32 default stays tested elsewhere)."""
    with jax.enable_x64(True):
        yield
