"""Helpers shared by the MJX tests (importable: pytest puts tests/sim on sys.path).

MJX compiles are slow on a 2-core CPU (15-45 s per scene and function), so every test here
compiles at most one function per configuration, at XLA backend optimisation level 0 (about 3x
faster to compile and about 2x slower to run, the right trade for short test horizons), and
tests share models through the ``scene_loader`` session fixture. tests/conftest.py sets
``--xla_cpu_use_fusion_emitters=false`` and the persistent compilation cache.
"""

import functools

import jax

from jaxasm import sim

# The five scenes of issue 4 (tested by default) and the extra pour scene (slow tests).
SCENE_NAMES = ("flashlight", "drill", "pool", "box", "head")
EXTRA_SCENES = tuple(name for name in sim.SCENES if name not in SCENE_NAMES)
FAST_COMPILE = {"xla_backend_optimization_level": 0}


def compile_fast(fn, *args, static_argnums=()):
    """``jax.jit(fn).lower(*args).compile()`` at optimisation level 0 (a ``Compiled``)."""
    return jax.jit(fn, static_argnums=static_argnums).lower(*args).compile(FAST_COMPILE)


@functools.cache
def _load(name):
    spec, mj_model = sim.load_scene(name)
    return spec, mj_model, sim.put_model(mj_model)


@functools.cache
def load_cached(name):
    """``(spec, mj_model, mjx_model)`` of a scene, loaded once per process."""
    spec, mj_model = sim.load_scene(name)
    return spec, mj_model, sim.put_model(mj_model)
