"""jaxasm: data-driven autonomous manipulation (Pastor's thesis) as pure, batched JAX programs."""

__version__ = "0.1.0"
