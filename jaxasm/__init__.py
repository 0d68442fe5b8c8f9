"""jaxasm: data-driven autonomous manipulation (Pastor's thesis) as pure, batched JAX programs."""

from jaxasm.skills import CheckpointError, Skill, load_skill, save_skill

__version__ = "0.1.0"

__all__ = ["CheckpointError", "Skill", "__version__", "load_skill", "save_skill"]
