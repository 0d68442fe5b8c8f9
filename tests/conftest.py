"""Strict JAX settings for every test, and the float32/float64 switch for numerics tests."""

import os
import sys

# Rendering tests use MuJoCo's offscreen renderer; mujoco reads MUJOCO_GL when first imported,
# and on a Linux machine without a display only EGL can work.
if sys.platform == "linux" and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ.setdefault("MUJOCO_GL", "egl")

# MJX-free tests: keep XLA's CPU defaults; a persistent cache keeps re-runs fast. Each pytest-xdist
# worker (the default suite runs on 2, see pyproject.toml) keeps its own cache directory, so two
# processes never write the same entry.
os.environ.setdefault(
    "JAX_COMPILATION_CACHE_DIR",
    os.path.join(
        os.path.dirname(__file__), "..", ".jax_cache", os.environ.get("PYTEST_XDIST_WORKER", "main")
    ),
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


# Files that compile several MJX programs, slowest first (measured with --durations on the
# 2-core VM). The default run splits whole files over two workers (pyproject.toml); handing the
# long files out first keeps one worker from finishing a long file alone at the end.
SLOW_FILES = (
    "sim/test_pool_sharding.py",
    "test_examples.py",
    "test_distributed.py",
    "sim/test_models.py",
    "sim/tasks/test_gradients.py",
    "sim/tasks/test_own_task_tutorial.py",
    "sim/tasks/test_grasp.py",
    "sim/tasks/test_pour.py",
    "sim/tasks/test_cap.py",
    "sim/tasks/test_pool.py",
    "sim/tasks/test_drill.py",
    "sim/test_env.py",
    "sim/test_sim_rollout.py",
    "sim/test_control.py",
    "experiments/test_dmp_experiments.py",
    "sim/tasks/test_box_flip.py",
)


def pytest_collection_modifyitems(session, config, items):
    root = os.path.dirname(__file__)

    def rank(item):
        path = os.path.relpath(str(item.path), root).replace(os.sep, "/")
        return SLOW_FILES.index(path) if path in SLOW_FILES else len(SLOW_FILES)

    items.sort(key=rank)  # stable: the order inside a file and among the rest is kept
