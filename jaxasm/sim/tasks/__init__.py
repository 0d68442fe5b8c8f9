"""Every simulated task of the thesis experiments behind one protocol and one registry.

``names()`` lists them, ``load(name, **overrides)`` loads one (its ``default_config()`` with the
overrides, and its models), ``register(name, ...)`` adds your own without touching the library
(see ``base`` for the protocol, and the README's bring-your-own-task tutorial).

Built-in tasks (thesis sections in brackets): ``pool`` (4.3.5), ``box_flip`` (4.3.6), ``grasp``
(5.3.5-5.3.6), ``drill`` (5.4.4-5.4.5), ``cap`` (5.5.3-5.5.4), ``pour`` (4.2), ``head`` (6.2) and
``arm`` (6.3). Each lives
in the module of its name; tasks may use ``jaxasm.pi2``, ``jaxasm.asm`` and ``jaxasm.gp``, the
substrate of ``jaxasm.sim`` never does.
"""

from jaxasm.sim.tasks.base import (
    PROTOCOL,
    Batch,
    Demonstration,
    Evaluation,
    Task,
    TaskDef,
    Trace,
    batch_axes,
    batch_environments,
    batch_rollouts,
    batch_size,
    definition,
    evaluator,
    load,
    names,
    native_batch_rollouts,
    pi2_rollouts,
    register,
)

__all__ = [
    "PROTOCOL",
    "Batch",
    "Demonstration",
    "Evaluation",
    "Task",
    "TaskDef",
    "Trace",
    "batch_axes",
    "batch_environments",
    "batch_rollouts",
    "batch_size",
    "definition",
    "evaluator",
    "load",
    "names",
    "native_batch_rollouts",
    "pi2_rollouts",
    "register",
]
