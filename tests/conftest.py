"""Strict JAX settings for every test, and the float32/float64 switch for numerics tests."""

import os

# MJX-free tests: keep XLA's CPU defaults; a persistent cache keeps re-runs fast.
os.environ.setdefault(
    "JAX_COMPILATION_CACHE_DIR", os.path.join(os.path.dirname(__file__), "..", ".jax_cache")
)

# MJX on CPU needs --xla_cpu_use_fusion_emitters=false (thousands of times faster steps; see
# jaxasm/sim/xla_flags.py). XLA reads XLA_FLAGS when the first backend is created, so this must
# run before any test touches JAX; a user's own setting of the flag is kept.
from jaxasm.sim.xla_flags import enable_mjx_cpu_flags  # noqa: E402

enable_mjx_cpu_flags()

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_numpy_rank_promotion", "raise")


@pytest.fixture(params=[False, True], ids=["f32", "x64"])
def x64(request):
    """Run the test with ``jax_enable_x64`` off and on; yields the float dtype in use."""
    with jax.enable_x64(request.param):
        yield np.dtype("float64" if request.param else "float32")


@pytest.fixture(params=[False, True], ids=["nojit", "jit"])
def maybe_jit(request):
    """Identity or ``jax.jit``, to run a numerics test both eagerly and compiled."""
    return jax.jit if request.param else (lambda f, **_: f)
