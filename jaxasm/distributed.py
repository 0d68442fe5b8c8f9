"""Several processes, one program: start-up, barriers and one-writer checkpoints.

jaxasm runs on JAX's own multi-controller runtime: every process (one per host, or one per GPU)
runs the same script, ``initialize`` connects them, and ``jax.devices()`` then lists the devices of
*all* processes. A ``pi2.rollout_mesh()`` over those devices splits the rollout batch of
``pi2.learner(mesh=)`` or ``tasks.evaluator(mesh=)`` across processes exactly as it does across the
devices of one process: each process samples and rolls out only the rows on its own devices, and
the update's reductions over the rollouts (Table 4.1, Steps 2-4: min/max and the normaliser of
the probabilities, the probability-weighted sum of the noise) become all-reduces over gloo (CPU)
or NCCL (GPU). Nothing else changes; every process ends with the same, replicated new policy.

What a process may read directly: replicated outputs (the new ``PI2State``, counts, the
noiseless cost). Per-rollout outputs (``LearnerInfo.costs``, ``aux``) stay split over the
processes; ``gather`` assembles them (a collective: every process must call it).

Typical script (the same on every process)::

    from jaxasm import distributed, pi2
    distributed.initialize()                  # SLURM / Open MPI: detected; else pass the three
    mesh = pi2.rollout_mesh()                 # every device of every process
    learner = pi2.learner(config, rollouts, mesh=mesh)
    state = learner.init(params)
    for i in range(n):
        state, info = learner.update(state, jax.random.fold_in(key, i))
    distributed.save_skill(path, Skill("stroke", config.dmp, state.params))  # process 0 writes

Launch lines are in ``docs/distributed.md``. Everything here is a thin layer over
``jax.distributed`` (its coordination service for barriers and the save's status) and
``jax.experimental.multihost_utils``; the only state is the runtime's own.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

CPU_COLLECTIVES = ("gloo", "mpi")


class ProcessInfo(NamedTuple):
    """Where this process stands in the run.

    Attributes:
        process_index: this process's id, 0..process_count - 1 (0 hosts the coordinator).
        process_count: number of processes.
        local_device_count: devices this process drives.
        device_count: devices of all processes (the size of ``pi2.rollout_mesh()``).
    """

    process_index: int
    process_count: int
    local_device_count: int
    device_count: int


def process_info() -> ProcessInfo:
    """``ProcessInfo`` of the running process (initialises JAX's backend if it is not yet)."""
    return ProcessInfo(
        jax.process_index(), jax.process_count(), jax.local_device_count(), jax.device_count()
    )


def _positive_int(name: str, value) -> None:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"{name} must be a positive int, got {value!r}")


def _check_address(address) -> None:
    host, sep, port = str(address).rpartition(":") if isinstance(address, str) else ("", "", "")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(
            f"coordinator_address must be 'host:port' (process 0's address and a free port), got "
            f"{address!r}"
        )


def initialize(
    coordinator_address: str | None = None,
    num_processes: int | None = None,
    process_id: int | None = None,
    *,
    local_device_ids=None,
    cluster_detection_method: str | None = None,
    initialization_timeout: int = 300,
    heartbeat_timeout_seconds: int = 100,
    shutdown_timeout_seconds: int = 300,
    cpu_collectives: str | None = None,
) -> ProcessInfo:
    """Connect this process to the others (``jax.distributed.initialize``); call it first.

    Three ways to start, all with the same script:

    * a cluster JAX detects (SLURM's ``srun``, Open MPI's ``mpirun``; ``mpi4py`` with
      ``cluster_detection_method="mpi4py"``): no arguments, JAX reads the coordinator, the process
      count and this process's id from the launcher's environment (on GPUs one device per
      process unless ``local_device_ids`` says otherwise);
    * by hand: the same ``coordinator_address`` (process 0's ``host:port``), ``num_processes``
      and each process's own ``process_id``;
    * one process (a laptop): ``num_processes=1`` returns at once without starting the runtime,
      so a script may pass its defaults unconditionally.

    Must run before anything touches a JAX device (``jax.devices()``, an array, a compile).

    Args:
        coordinator_address: ``"host:port"`` of process 0, where it starts the coordination
            service; every process passes the same one.
        num_processes: number of processes.
        process_id: this process's id in ``0 .. num_processes - 1``.
        local_device_ids: devices this process drives (default: all it sees; one per process
            under SLURM/Open MPI on GPUs).
        cluster_detection_method: force one of JAX's detectors (``"slurm"``, ``"ompi"``,
            ``"mpi4py"``, ...), or ``"deactivate"``.
        initialization_timeout: seconds to wait for every process to connect.
        heartbeat_timeout_seconds: a process that sends no heartbeat for this long counts as
            dead; the runtime then terminates every other process with an error saying so
            (so a crashed peer costs at most about this long, never a hang).
        shutdown_timeout_seconds: how long a finishing process waits for the others at exit.
        cpu_collectives: CPU collectives between processes, ``"gloo"`` or ``"mpi"`` (default:
            JAX's, gloo in jax 0.10). Ignored by GPUs, which use NCCL.

    Returns:
        ``ProcessInfo`` of this process.

    Raises:
        ValueError: a malformed ``coordinator_address``, a ``num_processes`` or timeout that is
            not a positive int, a ``process_id`` outside ``0 .. num_processes - 1``, an unknown
            ``cpu_collectives``, or nothing to start from (no cluster detected and the three
            arguments missing).
        RuntimeError: called twice, or after JAX has already started its backend.
    """
    if coordinator_address is not None:
        _check_address(coordinator_address)
    if num_processes is not None:
        _positive_int("num_processes", num_processes)
    if process_id is not None:
        if isinstance(process_id, bool) or not isinstance(process_id, int | np.integer):
            raise ValueError(f"process_id must be an int, got {process_id!r}")
        if process_id < 0 or (num_processes is not None and process_id >= num_processes):
            upper = "num_processes - 1" if num_processes is None else str(num_processes - 1)
            raise ValueError(f"process_id must lie in 0..{upper}, got {process_id}")
    for name, value in (
        ("initialization_timeout", initialization_timeout),
        ("heartbeat_timeout_seconds", heartbeat_timeout_seconds),
        ("shutdown_timeout_seconds", shutdown_timeout_seconds),
    ):
        _positive_int(name, value)
    if cpu_collectives is not None and cpu_collectives not in CPU_COLLECTIVES:
        raise ValueError(
            f"cpu_collectives must be one of {CPU_COLLECTIVES}, got {cpu_collectives!r}"
        )
    if num_processes == 1:
        return process_info()
    if cpu_collectives is not None:
        jax.config.update("jax_cpu_collectives_implementation", cpu_collectives)
    try:
        jax.distributed.initialize(
            coordinator_address,
            num_processes,
            None if process_id is None else int(process_id),
            local_device_ids=local_device_ids,
            cluster_detection_method=cluster_detection_method,
            initialization_timeout=int(initialization_timeout),
            heartbeat_timeout_seconds=int(heartbeat_timeout_seconds),
            shutdown_timeout_seconds=int(shutdown_timeout_seconds),
        )
    except ValueError as err:
        if "coordinator_address" in str(err) or "must be defined" in str(err):
            raise ValueError(
                "no cluster launcher detected (SLURM, Open MPI, ...) and coordinator_address, "
                "num_processes and process_id not all given; pass all three, or num_processes=1 "
                f"for a single process ({err})"
            ) from None
        raise
    return process_info()


def _client():
    """The runtime's coordination-service client (None in a single process).

    ``jax._src.distributed.global_state`` is private, but it is the one JAX's own
    ``jax.experimental.array_serialization`` and orbax use for their barriers: a barrier through
    the coordinator (gRPC) needs no device collective, so it has its own timeout and does not
    depend on gloo's fixed rendezvous deadline (see ``barrier``).
    """
    from jax._src import distributed as runtime

    return runtime.global_state.client if jax.process_count() > 1 else None


def _check_timeout(timeout_seconds) -> int:
    if isinstance(timeout_seconds, bool) or not isinstance(timeout_seconds, int | float):
        raise ValueError(f"timeout_seconds must be a positive number, got {timeout_seconds!r}")
    if not (np.isfinite(timeout_seconds) and timeout_seconds > 0):
        raise ValueError(f"timeout_seconds must be a positive number, got {timeout_seconds!r}")
    return max(1, int(timeout_seconds * 1000))


def barrier(name: str, *, timeout_seconds: float = 300) -> None:
    """Wait until every process has called ``barrier(name)`` (a no-op in a single process).

    The coordination service's barrier (no device collective). Besides ordering host work
    (files), it lines the processes up before their first collective: on CPU, gloo gives the
    processes a fixed ~30 s (not configurable in jaxlib 0.10) to meet at the first collective of
    a device group, so processes that compile a large program at different speeds should
    compile ahead (``learner.update.lower(state, key).compile()``), meet here, then run.

    Args:
        name: the barrier's name; every process passes the same one (a name may be reused by
            later barriers).
        timeout_seconds: how long to wait for the others.

    Raises:
        ValueError: an empty ``name`` or a ``timeout_seconds`` that is not positive.
        jax.errors.JaxRuntimeError: some process did not arrive in time (DEADLINE_EXCEEDED,
            with the count of those that did).
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"name must be a non-empty str, got {name!r}")
    timeout_ms = _check_timeout(timeout_seconds)
    client = _client()
    if client is not None:
        client.wait_at_barrier(f"jaxasm/{name}", timeout_in_ms=timeout_ms)


def gather(tree):
    """The global value of every ``jax.Array`` leaf of ``tree`` as NumPy, on every process.

    Arrays split over the processes (``LearnerInfo.costs``, ``aux``) are all-gathered, which is a
    collective: every process must call ``gather`` with arrays of the same shardings. Replicated
    and process-local arrays are read without communication; other leaves pass unchanged.
    """
    from jax.experimental import multihost_utils

    def one(x):
        if not isinstance(x, jax.Array):
            return x
        if x.is_fully_addressable:
            return np.asarray(x)
        if x.is_fully_replicated:
            return np.asarray(x.addressable_data(0))
        return np.asarray(multihost_utils.process_allgather(x, tiled=True))

    return jax.tree.map(one, tree)


def save_skill(path, skill, *, timeout_seconds: float = 300) -> Path:
    """Save ``skill`` from process 0 only; every process returns once it is on disk.

    Process 0 runs ``jaxasm.save_skill`` (a new version swapped in atomically, so a save killed
    at any moment, or another process of the run dying meanwhile, leaves the previous checkpoint
    loadable) and posts its outcome to the coordination service; all processes meet at a
    barrier, and the others check that they see the version process 0 wrote, so each may read
    it with ``load_skill`` right away. Process 0 is the writer because orbax stores NumPy arrays
    from process 0 only (``jaxasm.save_skill`` refuses other processes). ``path`` must lie on a
    filesystem every process sees. The skill the other processes pass is not used. Call it on
    every process.

    Args:
        path: checkpoint directory (see ``jaxasm.save_skill``).
        skill: the ``Skill`` (process 0's is saved).
        timeout_seconds: how long the processes wait for each other (``barrier``).

    Returns:
        The live version directory of the checkpoint, on every process.

    Raises:
        ValueError: on process 0, whatever ``save_skill`` refuses; on every process a
            ``timeout_seconds`` that is not positive.
        CheckpointError: on the other processes, when process 0's save failed (its error is
            raised there), or the version it wrote is not what this process sees at ``path``
            (not a shared filesystem).
    """
    from jaxasm.skills import CheckpointError, _atomic
    from jaxasm.skills import save_skill as save_one

    timeout_ms = _check_timeout(timeout_seconds)
    client = _client()
    if client is None:
        return save_one(path, skill)
    key = "jaxasm/save_skill"
    if jax.process_index() == 0:
        try:
            version = save_one(path, skill)
        except BaseException as e:  # the others must still learn of it, and stop waiting
            client.key_value_set(key, f"error:{type(e).__name__}", allow_overwrite=True)
            client.wait_at_barrier(key, timeout_in_ms=timeout_ms)
            client.wait_at_barrier(key + "/read", timeout_in_ms=timeout_ms)
            raise
        client.key_value_set(key, f"ok:{version.name}", allow_overwrite=True)
        client.wait_at_barrier(key, timeout_in_ms=timeout_ms)
        client.wait_at_barrier(key + "/read", timeout_in_ms=timeout_ms)
        return version
    client.wait_at_barrier(key, timeout_in_ms=timeout_ms)
    status = client.key_value_try_get(key)
    # Process 0 overwrites the key only in its next save, after everyone has read this one.
    client.wait_at_barrier(key + "/read", timeout_in_ms=timeout_ms)
    kind, _, detail = status.partition(":")
    if kind != "ok":
        raise CheckpointError(f"process 0 failed to save {path} ({detail}; see its error)")
    try:
        version = _atomic.current_version(path)
    except _atomic.NoCheckpoint as e:
        version, reason = None, str(e)
    if version is None or version.name != detail:
        seen = reason if version is None else f"it names {version.name}"
        raise CheckpointError(
            f"process {jax.process_index()} does not see the version {detail} process 0 wrote "
            f"to {path} ({seen}); path must be on a filesystem shared by every process"
        )
    return version
