"""Several processes (``jaxasm.distributed``): real ``jax.distributed`` runs of 2 local processes
x 2 emulated CPU devices each, their collectives over gloo, against one process of 4 devices and
one of 1 device.

* The PI² learner (via-point task of plain DMP rollouts, noiseless rollout in the batch): every
  process holds the same new policy, equal to the 4-device and the 1-device update within
  float32 reduction-order rounding (tolerance: 1e-5 of the largest weight); each process
  rolled out only its own half of the batch.
* A success count (``tasks.evaluator``) of a toy registered task split over the processes equals
  the one-process count exactly.
* Checkpoints: process 0 writes (``distributed.save_skill``), every process then reads it; a
  failed save raises on every process; other processes cannot write.
* A process killed mid-run: the survivor exits with the runtime's error within a bounded time,
  and the checkpoint holds the last completed save.

The MJX pool task over several processes is in ``tests/sim/test_pool_multi_process.py`` (slow).
"""

import json
import textwrap

import numpy as np
import pytest
from jaxasm_testing import launch_on_emulated_devices, run_on_emulated_devices

# Shared by every script: the via-point task of experiments/pi2_viapoint.py at a tiny size, and a
# toy registered task over the same DMP rollouts whose environments draw a random via-point.
COMMON = textwrap.dedent(
    """
    import json, sys
    from jaxasm import distributed
    coordinator, n_processes, process_id = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    info = distributed.initialize(coordinator, n_processes, process_id,
                                  initialization_timeout=60, heartbeat_timeout_seconds=HEARTBEAT,
                                  shutdown_timeout_seconds=30)
    import dataclasses
    from typing import NamedTuple
    import jax, jax.numpy as jnp, numpy as np
    from jaxasm import dmp, geometry, pi2
    from jaxasm.sim import tasks

    N, DT, T_VIA = 30, 1 / 29, 9
    VIA = jnp.asarray([0.2, 0.6])
    cfg = dmp.DMPConfig(2, n_basis=6)
    demo = geometry.min_jerk_path([0.0, 0.0], [1.0, 1.0], N)
    params = dmp.fit(cfg, demo, DT)
    config = pi2.PI2Config(cfg, N, DT, n_rollouts=8, noise_std=(2.0, 2.0), control_cost=1e-3)

    def rollouts(noisy):
        traj = dmp.rollout_batch(cfg, noisy, N, DT)
        c = 1e-6 * jnp.sum(traj.acc**2, axis=-1)
        c = c.at[:, T_VIA].add(1e4 * jnp.sum((traj.pos[:, T_VIA] - VIA) ** 2, axis=-1))
        return c, jnp.all(jnp.isfinite(traj.pos), axis=(1, 2))

    @dataclasses.dataclass(frozen=True)
    class ToyConfig:
        tolerance: float = 0.1

    class ToyOutcome(NamedTuple):
        success: jax.Array
        miss: jax.Array

    def reset(config, model, key):  # one environment: a target near the demonstrated path
        return demo[T_VIA] + jax.random.uniform(key, (2,), minval=-0.15, maxval=0.15)

    def rollout(config, model, state, p):
        pos = dmp.rollout(cfg, p, N, DT).pos
        world = jnp.broadcast_to(state, pos.shape)
        ok = jnp.all(jnp.isfinite(pos), -1)
        return tasks.Trace(pos, world, pos, ok, ~jnp.all(ok))

    def cost(config, model, trace):
        miss = jnp.sum((trace.plan[T_VIA] - trace.world[T_VIA]) ** 2)
        return jnp.zeros(N).at[T_VIA].set(miss), jnp.all(trace.valid)

    def outcome(config, model, trace):
        miss = jnp.linalg.norm(trace.plan[T_VIA] - trace.world[T_VIA])
        return ToyOutcome(miss < config.tolerance, miss)

    tasks.register(
        "toy_via", default_config=ToyConfig, load=lambda c: (None, jnp.zeros(())), reset=reset,
        rollout=rollout, cost=cost, outcome=outcome,
        demonstration=lambda c, m: tasks.Demonstration(None, DT, params),
    )
    toy = tasks.load("toy_via")
    """
)

LEARN = COMMON + textwrap.dedent(
    """
    import jaxasm
    from jaxasm import Skill, load_skill, CheckpointError
    path = sys.argv[4]
    assert info.process_count == n_processes and info.local_device_count == 4 // n_processes
    assert jax.device_count() == 4
    if n_processes == 1:
        meshes = {"one": pi2.rollout_mesh(jax.devices()[:1]), "four": pi2.rollout_mesh()}
    else:
        meshes = {"multi": pi2.rollout_mesh()}
    out = {"initial": np.asarray(params.weights).tolist()}
    for name, mesh in meshes.items():
        learner = pi2.learner(config, rollouts, mesh=mesh, noiseless=True)
        state, key = learner.init(params), jax.random.key(3)
        update = learner.update.lower(state, key).compile()
        distributed.barrier("compiled")  # gloo's first collective waits only ~30 s for peers
        for i in range(2):
            state, step = update(state, jax.random.fold_in(key, i))
        if name == "multi":
            # Each process rolled out only the rows of its own two devices.
            rows = sorted(s.index[0].start for s in step.costs.addressable_shards)
            assert not step.costs.is_fully_addressable
            assert rows == [4 * process_id, 4 * process_id + 2], rows
        ev = tasks.evaluator(toy, 64, mesh=mesh)(params, jax.random.key(11))
        out[name] = {
            "weights": np.asarray(state.params.weights).tolist(),
            "noise_std": np.asarray(state.noise_std).tolist(),
            "noiseless_cost": float(step.noiseless_cost),
            "costs": distributed.gather(step.costs).tolist(),
            "n_valid": int(step.n_valid),
            "n_success": int(ev.n_success), "n_valid_trials": int(ev.n_valid),
        }
    if n_processes > 1:
        # Process 0 writes; then every process reads the same skill.
        skill = Skill("viapoint", cfg, state.params, metadata={"processes": n_processes})
        version = distributed.save_skill(path, skill)
        loaded = load_skill(path)
        assert np.array_equal(np.asarray(loaded.params.weights), np.asarray(state.params.weights))
        out["version"] = version.name
        # A save process 0 refuses raises there and a CheckpointError on the other process; the
        # checkpoint is untouched.
        bad = Skill("viapoint", cfg, state.params._replace(tau=jnp.float32(-1.0)))
        try:
            distributed.save_skill(path, bad)
        except CheckpointError as err:
            assert process_id == 1 and "process 0 failed" in str(err), err
            out["refused"] = "CheckpointError"
        except ValueError as err:
            assert process_id == 0 and "tau" in str(err), err
            out["refused"] = "ValueError"
        else:
            raise AssertionError("a skill with tau < 0 was saved")
        distributed.barrier("refused", timeout_seconds=60)
        with open(f"{path}/CURRENT") as f:
            assert f.read().strip() == version.name
        # orbax writes NumPy arrays from process 0 only: the plain save refuses the others.
        if process_id == 1:
            try:
                jaxasm.save_skill(path, skill)
            except ValueError as err:
                assert "process 1" in str(err), err
            else:
                raise AssertionError("process 1 wrote a checkpoint")
        distributed.barrier("checked")
    try:
        pi2.learner(dataclasses.replace(config, n_rollouts=6), rollouts, mesh=pi2.rollout_mesh())
    except ValueError as err:
        assert "n_rollouts" in str(err) and "divisible" in str(err), err
    else:
        raise AssertionError("6 rollouts on 4 devices were accepted")
    if n_processes > 1:
        try:
            pi2.learner(config, rollouts, mesh=pi2.rollout_mesh(), jit=False)
        except ValueError as err:
            assert "jit=False" in str(err), err
        else:
            raise AssertionError("host rollouts over a mesh of two processes were accepted")
    try:
        tasks.evaluator(toy, 6, mesh=pi2.rollout_mesh())
    except ValueError as err:
        assert "n_trials" in str(err), err
    else:
        raise AssertionError("6 trials on 4 devices were accepted")
    print("OK", json.dumps(out))
    """
)

# Seconds without a heartbeat before the runtime declares a process dead: short where a process
# is killed on purpose (the survivor's wait), generous elsewhere (a loaded CI machine).
HEARTBEAT = 10


def script(body: str, heartbeat: int = 60) -> str:
    return body.replace("HEARTBEAT", str(heartbeat))


def results_of(line: str) -> dict:
    return json.loads(line.split(" ", 1)[1])


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The learner script in 2 processes x 2 devices and in 1 process x 4 devices."""
    path = str(tmp_path_factory.mktemp("ckpt") / "skill")
    multi = run_on_emulated_devices(script(LEARN), 2, 300, n_processes=2, args=[path])
    single = run_on_emulated_devices(script(LEARN), 4, 300, args=[path + "-single"])
    return [results_of(line) for line in multi], results_of(single), path


def test_every_process_ends_with_the_same_policy(runs):
    multi, _, _ = runs
    a, b = multi[0]["multi"], multi[1]["multi"]
    assert a == b  # bit for bit: weights, noise, costs, counts


def test_update_does_not_depend_on_the_number_of_processes(runs):
    multi, single, _ = runs
    got = multi[0]["multi"]
    w = np.asarray(got["weights"])
    for name in ("four", "one"):
        ref = single[name]
        tol = 1e-5 * max(1.0, np.abs(ref["weights"]).max())
        # float32 reductions (sums over rollouts) are ordered differently: rounding only.
        np.testing.assert_allclose(w, ref["weights"], rtol=0, atol=tol)
        np.testing.assert_allclose(got["costs"], ref["costs"], rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(got["noiseless_cost"], ref["noiseless_cost"], rtol=1e-5)
        assert got["n_valid"] == ref["n_valid"] == 8
        assert got["noise_std"] == ref["noise_std"]
    assert np.ptp(got["costs"]) > 0  # the rollouts differ: the weighting is not uniform
    assert np.abs(w - np.asarray(single["initial"])).max() > 100 * tol  # the policy moved


def test_success_count_split_over_processes_equals_one_process(runs):
    multi, single, _ = runs
    got = multi[0]["multi"]
    for name in ("four", "one"):
        assert got["n_success"] == single[name]["n_success"]
        assert got["n_valid_trials"] == single[name]["n_valid_trials"] == 64
    assert 0 < got["n_success"] < 64  # a count that could have differed


def test_one_process_writes_every_process_reads(runs):
    from jaxasm import load_skill

    multi, _, path = runs
    assert multi[0]["version"] == multi[1]["version"]
    assert {multi[0]["refused"], multi[1]["refused"]} == {"CheckpointError", "ValueError"}
    skill = load_skill(path)  # the last save (writer 0), after the refused one
    assert skill.metadata == {"processes": 2}
    np.testing.assert_array_equal(skill.params.weights, multi[0]["multi"]["weights"])


KILLED = COMMON + textwrap.dedent(
    """
    import os, signal, time
    from jaxasm import Skill
    path, victim = sys.argv[4], int(sys.argv[5])
    learner = pi2.learner(config, rollouts, mesh=pi2.rollout_mesh())
    state, key = learner.init(params), jax.random.key(0)
    for i in range(100):
        state, _ = learner.update(state, jax.random.fold_in(key, i))
        distributed.save_skill(path, Skill("viapoint", cfg, state.params))
        print("SAVED", json.dumps(np.asarray(state.params.weights).tolist()), flush=True)
        if i == 2 and process_id == victim:
            print("DYING", time.time(), flush=True)
            os.kill(os.getpid(), signal.SIGKILL)
    print("OK never: the run went on without its other process")
    """
)


@pytest.mark.parametrize("victim", [1, 0], ids=["worker-killed", "coordinator-killed"])
def test_survivor_of_a_killed_process_exits_with_an_error(tmp_path, victim):
    from jaxasm import load_skill

    path = str(tmp_path / "skill")
    timeout = 120  # seconds for the whole run; a hang would be killed here and fail below
    results = launch_on_emulated_devices(
        script(KILLED, HEARTBEAT), 2, n_processes=2, timeout=timeout, args=[path, victim]
    )
    dead, survivor = results[victim], results[1 - victim]
    assert dead.returncode == -9, (dead.returncode, dead.stderr[-2000:])
    assert "DYING" in dead.stdout
    assert survivor.returncode not in (0, -9), (survivor.returncode, survivor.stderr[-3000:])
    # The runtime names the cause: the other task died / stopped its heartbeats, or its gloo
    # connection was reset.
    reasons = (
        "another task died",
        "stopped sending heartbeats",
        "Connection reset by peer",
        "Connection closed by peer",
    )
    assert any(r in survivor.stderr for r in reasons), survivor.stderr[-3000:]
    # Bounded: within the heartbeat timeout plus start-up slack of the victim's death.
    assert survivor.seconds - dead.seconds < HEARTBEAT + 30, (survivor.seconds, dead.seconds)
    # The checkpoint is the last one both processes completed, intact.
    saved = [line for line in survivor.stdout.splitlines() if line.startswith("SAVED")]
    assert len(saved) >= 3
    skill = load_skill(path)
    np.testing.assert_array_equal(skill.params.weights, json.loads(saved[2].split(" ", 1)[1]))


def test_initialize_refuses_bad_arguments():
    from jaxasm import distributed

    bad = [
        (dict(coordinator_address="localhost", num_processes=2, process_id=0), "coordinator"),
        (dict(coordinator_address="h:70000", num_processes=2, process_id=0), "coordinator"),
        (dict(coordinator_address="h:1234", num_processes=0, process_id=0), "num_processes"),
        (dict(coordinator_address="h:1234", num_processes=2, process_id=2), "process_id"),
        (dict(coordinator_address="h:1234", num_processes=2, process_id=-1), "process_id"),
        (dict(num_processes=2, process_id=0, heartbeat_timeout_seconds=0), "heartbeat"),
        (dict(num_processes=1, cpu_collectives="nccl"), "cpu_collectives"),
    ]
    for kwargs, name in bad:
        with pytest.raises(ValueError, match=name):
            distributed.initialize(**kwargs)
    # One process needs no runtime: nothing is started, and the helpers work alone.
    info = distributed.initialize(num_processes=1)
    assert info.process_count == 1 and info.process_index == 0
    distributed.barrier("alone")
    for name, timeout in (("", 1), ("x", 0), ("x", float("nan"))):
        with pytest.raises(ValueError, match="name" if not name else "timeout_seconds"):
            distributed.barrier(name, timeout_seconds=timeout)
    import jax.numpy as jnp

    got = distributed.gather({"a": jnp.arange(3), "b": None, "c": 2.0})
    assert isinstance(got["a"], np.ndarray) and got["a"].tolist() == [0, 1, 2]
    assert got["b"] is None and got["c"] == 2.0
