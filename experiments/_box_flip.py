"""Shared by pi2_box_flip and failure_detection: settings, demonstration fit, PI² learning and
randomised evaluation of the box flip (thesis Sec. 4.3.6). The task itself (12-D map, costs,
rollouts) lives in ``jaxasm.sim.box_flip``.

Two rollout back-ends with the same model, randomisation draws and costs:
    ``"native"``  MuJoCo's C rollouts on CPU threads (quick mode: MJX on this 2-core CPU runs
                  about 1,200 physics steps/s at batch 100 after a 2-4 min compile, MuJoCo's C
                  rollouts about 4,500 on two threads);
    ``"mjx"``     jitted MJX rollouts (``box_flip.batch_rollouts``; full mode, GPU).
"""

from __future__ import annotations

import dataclasses
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxasm import dmp, pi2
from jaxasm.sim import box_flip as bf

SEED_LEARN, SEED_CURVE, SEED_EVAL_INITIAL, SEED_EVAL_LEARNED = 1, 2, 3, 4


@dataclasses.dataclass(frozen=True)
class Settings:
    """Sizes of one learning run.

    Attributes:
        backend: ``"native"`` (CPU, MuJoCo C rollouts) or ``"mjx"`` (jitted MJX, for a GPU).
        duration: rollout and demonstration length (s); the thesis's demonstration took 4 s.
        n_basis: basis functions per DMP dimension.
        n_rollouts: K noisy rollouts per update.
        n_updates: PI² updates.
        n_curve: randomised noiseless rollouts per point of the learning curve (Fig. 4.18).
        n_trials: randomised noiseless trials per success-rate evaluation (thesis: 100 / 200).
        chunk: evaluation batch size.
        noise_scale: factor on the exploration std of Sec. 4.3.6.
        noise_decay: exploration decay per update.
    """

    backend: str = "native"
    duration: float = 4.0
    n_basis: int = 60
    n_rollouts: int = 16
    n_updates: int = 12
    n_curve: int = 16
    n_trials: int = 200
    chunk: int = 100
    noise_scale: float = 1.0
    noise_decay: float = 0.95


QUICK = Settings()
# Two MJX batch sizes (K for learning, 512 for the curve and the evaluation): two compiles.
FULL = Settings(backend="mjx", n_rollouts=2048, n_updates=20, n_curve=512, n_trials=1024, chunk=512)


def settings_for(quick: bool) -> Settings:
    """Quick (CPU) or full (GPU) settings."""
    return QUICK if quick else FULL


def learned_policy(problem: Problem, skill_dir, key, log=None):
    """The learned box-flip DMP: the skill saved by pi2_box_flip in ``skill_dir`` if present,
    else learned here with ``learn`` (same settings and key as pi2_box_flip).

    Returns:
        (params, source) with source ``"checkpoint"`` or ``"learned"``.
    """
    from pathlib import Path

    from jaxasm.skills import load_skill

    if skill_dir is not None and (Path(skill_dir) / "CURRENT").exists():
        skill = load_skill(skill_dir)
        if skill.config == problem.cfg and skill.metadata.get("duration") == problem.task.duration:
            return skill.params, "checkpoint"
        if log is not None:
            log(f"skill in {skill_dir} does not match these settings; learning again")
    return learn(problem, key, log=log).state.params, "learned"


class Problem(NamedTuple):
    """Everything a run needs: task, models, DMP config, demonstration and its fitted DMP."""

    task: bf.BoxFlipTask
    mj_model: object
    model: object  # mjx.Model, or None for the native back-end
    cfg: dmp.DMPConfig
    demo: np.ndarray  # [T, 12]
    params: dmp.DMPParams
    settings: Settings


def make_problem(settings: Settings) -> Problem:
    """Load the scene, design the demonstration and fit the 12-D DMP to it (Sec. 4.1)."""
    from jaxasm import sim

    spec, mj_model = sim.load_scene("box")
    task = bf.make_task(spec, mj_model, duration=settings.duration)
    model = sim.put_model(mj_model) if settings.backend == "mjx" else None
    cfg = bf.dmp_config(settings.n_basis)
    demo = bf.demonstration(task)
    params = dmp.fit(cfg, demo.astype(np.float32), task.dt, method="ridge")
    return Problem(task, mj_model, model, cfg, demo, params, settings)


def reproduction_error(problem: Problem, params: dmp.DMPParams) -> float:
    """Max |plan - demonstration| over time and dimensions (m or rad)."""
    plan = dmp.rollout(problem.cfg, params, problem.task.n_steps, problem.task.dt).pos
    return float(np.abs(np.asarray(plan) - problem.demo).max())


def _tile(params: dmp.DMPParams, n: int) -> dmp.DMPParams:
    def tile(x):
        return None if x is None else jnp.broadcast_to(x, (n, *jnp.shape(x)))

    return dmp.DMPParams(
        tile(params.weights), tile(params.start), tile(params.goal), params.tau,
        tile(params.amplitude),
    )  # fmt: skip


class Rollouts:
    """Batched rollouts of DMP policies on the chosen back-end (compiled once per batch size)."""

    def __init__(self, problem: Problem, nthread: int = 2):
        self.p = problem
        self.nthread = nthread
        task, cfg = problem.task, problem.cfg
        self._plans = jax.jit(lambda params: bf.plans(task, cfg, params))
        self._mjx = {}

    def plans(self, params: dmp.DMPParams) -> jax.Array:
        return self._plans(params)

    def run(self, params: dmp.DMPParams, key: jax.Array) -> bf.BatchResult:
        """Batched ``params`` (weights [B, 12, n_basis]) in B environments drawn from ``key``."""
        plan = self.plans(params)
        if self.p.settings.backend == "native":
            return bf.native_batch_rollouts(
                self.p.task, self.p.mj_model, plan, key, nthread=self.nthread
            )
        b = plan.shape[0]
        if b not in self._mjx:
            task, model = self.p.task, self.p.model
            self._mjx[b] = jax.jit(lambda pl, k: bf.batch_rollouts(task, model, pl, k))
        return jax.tree.map(np.asarray, self._mjx[b](plan, key))

    def evaluate(self, params: dmp.DMPParams, key: jax.Array, n: int, chunk: int):
        """Noiseless ``params`` in ``n`` randomised environments, in chunks of ``chunk``."""
        out = []
        for i, start in enumerate(range(0, n, chunk)):
            b = min(chunk, n - start)
            out.append(self.run(_tile(params, b), jax.random.fold_in(key, i)))
        return bf.BatchResult(*(np.concatenate(f) for f in zip(*out)))


class Learned(NamedTuple):
    """Result of ``learn``: final PI² state and learning curve (per update, initial first)."""

    state: pi2.PI2State
    curve_cost: np.ndarray  # [U + 1] mean total cost of the noiseless policy (n_curve envs)
    curve_success: np.ndarray  # [U + 1] success fraction of the noiseless policy
    rollout_cost: np.ndarray  # [U] mean total cost of the valid noisy rollouts
    rollout_success: np.ndarray  # [U] success fraction of the noisy rollouts
    n_valid: np.ndarray  # [U]
    n_rollouts: np.ndarray  # [U + 1] rollouts used so far
    wall_s: float


def pi2_config(problem: Problem) -> pi2.PI2Config:
    s = problem.settings
    return pi2.PI2Config(
        problem.cfg,
        problem.task.n_steps,
        problem.task.dt,
        n_rollouts=s.n_rollouts,
        noise_std=bf.exploration_std(s.noise_scale),
        noise_decay=s.noise_decay,
    )


def learn(problem: Problem, key: jax.Array, log=None) -> Learned:
    """PI² from the fitted demonstration (Table 4.1), with the learning curve of Fig. 4.18."""
    s = problem.settings
    config = pi2_config(problem)
    ro = Rollouts(problem)
    state = pi2.init(config, problem.params)
    k_curve = jax.random.fold_in(key, SEED_CURVE)

    def noiseless(params):
        res = ro.evaluate(params, k_curve, s.n_curve, min(s.n_curve, s.chunk))
        return float(np.mean(res.costs.sum(-1)[res.valid])), float(res.success.mean())

    c0, s0 = noiseless(state.params)
    curve_cost, curve_succ, r_cost, r_succ, n_valid = [c0], [s0], [], [], []
    t0 = time.perf_counter()
    for i in range(s.n_updates):
        k = jax.random.fold_in(jax.random.fold_in(key, SEED_LEARN), i)
        # The same computation as box_flip.make_pi2_step, split so that the rollouts share one
        # compiled program with the noiseless evaluations.
        k_noise, k_env = jax.random.split(k)
        noisy, eps = pi2.sample(config, state, k_noise)
        res = ro.run(noisy, k_env)
        state = pi2.update(config, state, eps, jnp.asarray(res.costs), jnp.asarray(res.valid))
        total, valid, succ = res.costs.sum(-1), res.valid, res.success
        c, sc = noiseless(state.params)
        curve_cost.append(c)
        curve_succ.append(sc)
        r_cost.append(float(np.mean(total[valid])) if valid.any() else float("nan"))
        r_succ.append(float(np.mean(succ)))
        n_valid.append(int(valid.sum()))
        if log is not None:
            log(
                f"PI2 update {i + 1}/{s.n_updates}: noiseless cost {c:.1f} (success {sc:.2f}), "
                f"rollouts {r_cost[-1]:.1f} (success {r_succ[-1]:.2f}, valid {n_valid[-1]}/"
                f"{s.n_rollouts}) [{time.perf_counter() - t0:.0f} s]"
            )
    used = np.arange(s.n_updates + 1) * s.n_rollouts
    return Learned(
        state,
        np.array(curve_cost),
        np.array(curve_succ),
        np.array(r_cost),
        np.array(r_succ),
        np.array(n_valid),
        used,
        time.perf_counter() - t0,
    )
