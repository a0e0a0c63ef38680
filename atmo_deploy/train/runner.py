"""The training loop of ``atmo-train``: collect, update, evaluate, checkpoint, export.

One iteration (rsl_rl's ``OnPolicyRunner`` loop, written out so that it can evaluate on a wall
clock and keep the best policy)::

    for each of `horizon` control steps: a ~ pi(obs); obs, r, done = env.step(a); store
    GAE returns; PPO update (epochs x minibatches)
    every eval_interval_s (or eval_interval_steps): deterministic evaluation -> time-to-quality
        curve, keep the best

Outputs in the run directory: ``config.yaml`` (the full config, loadable with ``--config``),
``run.yaml`` (seed, randomisation source, the machine's raw-stepping baseline in env-steps/s,
see :mod:`atmo_deploy.train.throughput`), ``metrics.csv`` (one row per
update: throughput, losses, reward terms, training-episode statistics), ``curve.csv``
(deterministic success and touchdown tilt against wall time) with ``curve.png``,
``checkpoint.pt`` (resumable) and
the exported bundle of the best evaluated policy in ``policy/``.
"""

from __future__ import annotations

import csv
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml
from tqdm import tqdm

from atmo_deploy.files import replace_atomically
from atmo_deploy.landing import MAX_TOUCHDOWN_SPEED_M_S, SUCCESS_RADIUS_M
from atmo_deploy.train.config import PPOConfig, TrainConfig
from atmo_deploy.train.domain import DomainRanges
from atmo_deploy.train.env import AtmoEnv, Step
from atmo_deploy.train.evaluate import EvalSpec, evaluate
from atmo_deploy.train.export import bundle_metadata, export_bundle
from atmo_deploy.train.ppo import DeterministicPolicy, RslVecEnv, build_ppo
from atmo_deploy.train.report import (
    BUNDLE_DIR,
    CURVE_FILE,
    plot_curves,
    quality_score,
    read_curve,
)
from atmo_deploy.train.throughput import raw_step_rate
from atmo_deploy.vehicle import Vehicle

CHECKPOINT_FILE = "checkpoint.pt"
CURVE_FIELDS = ("wall_s", "env_steps", "iteration", "success_rate", "touchdown_tilt_deg_mean",
                "touchdown_speed_mean", "final_distance_mean", "score")


@dataclass
class TrainResult:
    """What a run produced.

    Attributes:
        bundle: directory of the exported policy bundle.
        env_steps: environment steps trained.
        wall_s: training wall time (s), evaluations included.
        evaluation: final evaluation summary of the exported policy.
        curve: rows of the time-to-quality curve.
    """

    bundle: Path
    env_steps: int
    wall_s: float
    evaluation: dict[str, Any]
    curve: list[dict[str, Any]] = field(default_factory=list)


class _EpisodeStats:
    """Statistics of training episodes that ended during one iteration (stochastic policy;
    a belly landing ends the episode as terminated, so it never counts as a success)."""

    def __init__(self) -> None:
        self.ended = 0
        self.success = 0
        self.tilt: list[np.ndarray] = []

    def add(self, step: Step) -> None:
        done = step.terminated | step.truncated
        self.ended += int(done.sum())
        ok = step.truncated & step.first_contact & (step.touchdown_distance < SUCCESS_RADIUS_M) \
            & (step.touchdown_speed <= MAX_TOUCHDOWN_SPEED_M_S)
        self.success += int(ok.sum())
        self.tilt.append(step.touchdown_tilt_rad[done & step.first_contact])

    def summary(self) -> dict[str, float]:
        tilt = np.concatenate(self.tilt) if self.tilt else np.zeros(0)
        return {"train_success": self.success / self.ended if self.ended else float("nan"),
                "train_tilt_deg": float(np.degrees(tilt.mean())) if tilt.size else float("nan"),
                "episodes_ended": self.ended}


@dataclass
class Iteration:
    """One PPO iteration's results.

    Attributes:
        obs: the observations after the rollout (the next rollout starts from them).
        collect_s: rollout wall time (s; environment steps and actor inference).
        update_s: PPO update wall time (s; epochs x minibatches).
        wait_s: wall time (s) the loop spent in the update and not collecting: ``update_s``
            one after the other, the wait for the update's thread when overlapped.
        env_steps: environment steps collected (N x horizon; twice that in an overlapped
            loop's first iteration, which also collects the rollout of its first update).
        mean_reward: mean reward per environment step of the rollout.
        losses: rsl_rl's losses by name.
        stats: the training episodes that ended in the rollout.
        log: the last step's reward terms (``extras["log"]``).
    """

    obs: Any
    collect_s: float
    update_s: float
    wait_s: float
    env_steps: int
    mean_reward: float
    losses: dict[str, float]
    stats: _EpisodeStats
    log: dict[str, float]


def collect_rollout(alg: Any, venv: RslVecEnv, obs: Any, horizon: int
                    ) -> tuple[Any, float, _EpisodeStats, dict[str, float]]:
    """Fill the PPO storage with ``horizon`` steps of every environment (stochastic policy);
    (next observations, mean reward per step, ended episodes, the last step's reward terms).
    The returns are left to the loop: it computes them with the critic it updates from."""
    stats = _EpisodeStats()
    reward_sum = 0.0
    extras: dict[str, Any] = {"log": {}}
    with torch.inference_mode():
        for _ in range(horizon):
            actions = alg.act(obs)
            obs, rewards, dones, extras = venv.step(actions)
            alg.process_env_step(obs, rewards, dones, extras)
            stats.add(venv.last_step)
            reward_sum += float(rewards.mean())
    return obs, reward_sum / horizon, stats, extras["log"]


def ppo_iteration(alg: Any, venv: RslVecEnv, obs: Any, horizon: int) -> Iteration:
    """Collect ``horizon`` steps of every environment with the stochastic policy, then run
    the PPO update (the training loop's body; ``make bench`` times the same function)."""
    t0 = time.perf_counter()
    obs, mean_reward, stats, log = collect_rollout(alg, venv, obs, horizon)
    with torch.inference_mode():  # the storage's tensors were made in inference mode
        alg.compute_returns(obs)
    t1 = time.perf_counter()
    losses = alg.update()
    t2 = time.perf_counter()
    return Iteration(obs=obs, collect_s=t1 - t0, update_s=t2 - t1, wait_s=t2 - t1,
                     env_steps=venv.num_envs * horizon, mean_reward=mean_reward,
                     losses=losses, stats=stats, log=log)


class SequentialIterations:
    """PPO iterations one after the other (:func:`ppo_iteration`), the default loop."""

    def __init__(self, alg: Any, venv: RslVecEnv) -> None:
        self.alg = alg
        self.venv = venv

    def __call__(self, obs: Any, horizon: int) -> Iteration:
        """One iteration: collect, then update."""
        return ppo_iteration(self.alg, self.venv, obs, horizon)

    def close(self) -> None:
        """Nothing to stop."""


def iteration_loop(alg: Any, venv: RslVecEnv, ppo: PPOConfig, seed: int = 0
                   ) -> SequentialIterations | OverlappedIterations:
    """The training loop's body for ``ppo``: overlapped (``ppo.overlap_update``, its
    collector's actions drawn from a generator seeded with ``seed``) or not."""
    return OverlappedIterations(alg, venv, ppo, seed) if ppo.overlap_update \
        else SequentialIterations(alg, venv)


class OverlappedIterations:
    """PPO iterations whose update runs on a second thread while the next rollout is collected
    (``ppo.overlap_update``). The collector draws its actions from a generator of its own,
    seeded with ``seed``, so a seeded run repeats whatever the two threads' timing.

    A collector (a second rsl_rl ``PPO`` with its own actor, critic and storage) acts with a
    copy of the learner's policy and value function taken before each update, so the rollout
    that update k's thread overlaps with is the one update k+1 trains on: one update of policy
    lag. Before each update the stored rollout is re-anchored at the learner as it is then
    (:meth:`_reanchor`): its values, returns and advantages are recomputed with the learner's
    critic, its log-probabilities and distribution parameters with the learner's policy, and
    each advantage is importance-weighted from the acting copy to the learner (the decoupled
    PPO objective of Hilton et al. 2021). The two storages swap after each iteration. The
    learner alone is checkpointed and evaluated.
    """

    def __init__(self, learner: Any, venv: RslVecEnv, ppo: PPOConfig, seed: int = 0) -> None:
        self.learner = learner
        self.venv = venv
        self.collector = build_ppo(venv, ppo, sampling_seed=seed)
        self.collector.train_mode()
        self.pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="ppo-update")
        self.weight_max = ppo.overlap_weight_max
        self.bootstrap_obs: Any = None
        self.primed = False

    def __call__(self, obs: Any, horizon: int) -> Iteration:
        """One iteration: update on the stored rollout ‖ collect the next one."""
        env_steps = 0
        if not self.primed:  # the first update needs a rollout to train on
            self._sync()
            obs = collect_rollout(self.collector, self.venv, obs, horizon)[0]
            self._swap(obs)
            self.primed = True
            env_steps += self.venv.num_envs * horizon
        self._sync()
        t0 = time.perf_counter()
        update = self.pool.submit(self._update)
        obs, mean_reward, stats, log = collect_rollout(self.collector, self.venv, obs, horizon)
        t1 = time.perf_counter()
        losses, update_s = update.result()
        t2 = time.perf_counter()
        self._swap(obs)
        return Iteration(obs=obs, collect_s=t1 - t0, update_s=update_s, wait_s=t2 - t1,
                         env_steps=env_steps + self.venv.num_envs * horizon,
                         mean_reward=mean_reward, losses=losses, stats=stats, log=log)

    def close(self) -> None:
        """Stop the update thread."""
        self.pool.shutdown(wait=True)

    def _update(self) -> tuple[dict[str, float], float]:
        """The learner's PPO update on its storage (the update thread) and its wall time (s)."""
        start = time.perf_counter()
        self._reanchor()
        losses = self.learner.update()
        return losses, time.perf_counter() - start

    def _reanchor(self) -> None:
        """Anchor the stored rollout at the learner as it is now, the proximal policy.

        - Values, returns and advantages: recomputed (GAE, rsl_rl's ``compute_returns``) with
          the learner's critic on the stored observations and :attr:`bootstrap_obs`; only the
          time-out bootstrap already folded into the rewards stays the acting copy's.
        - Log-probabilities and distribution parameters (mean, std): the learner's policy on
          the stored observations and actions, so PPO's ratio, clip and adaptive-KL step
          start from the learner.
        - Each advantage times the importance weight min(pi_learner / pi_acting,
          ``ppo.overlap_weight_max``) of its action.

        rsl_rl's clipped surrogate then becomes the decoupled objective of Hilton et al. 2021
        (*Batch size-invariance for policy optimization*), E_acting[w min(r A, clip(r) A)]
        with r = pi / pi_learner and w = pi_learner / pi_acting. Measured on this task
        (docs/training.md): without the policy re-anchoring the adaptive schedule cut the
        learning rate to 2e-5..4e-4 and learning stalled; without the critic's, the value
        loss was 4-8 times the sequential loop's and success was 0.06 at 8.4 M env-steps
        (0.40-0.92 one after the other).
        """
        storage = self.learner.storage
        actor = self.learner.actor
        with torch.inference_mode():  # the storage's tensors were made in inference mode
            obs = storage.observations.flatten(0, 1)
            actor(obs, stochastic_output=True)
            log_prob = actor.get_output_log_prob(storage.actions.flatten(0, 1))
            log_prob = log_prob.view_as(storage.actions_log_prob)
            weight = torch.exp(log_prob - storage.actions_log_prob)
            storage.actions_log_prob.copy_(log_prob)
            for stored, now in zip(storage.distribution_params, actor.output_distribution_params,
                                   strict=True):
                stored.copy_(now.view_as(stored))
            values = self.learner.critic(obs)
            storage.values.copy_(values.view_as(storage.values))
            self.learner.compute_returns(self.bootstrap_obs)
            storage.advantages.mul_(weight.clamp(max=self.weight_max))

    def _sync(self) -> None:
        """The collector acts with the learner's current networks (normalisers included)."""
        self.collector.actor.load_state_dict(self.learner.actor.state_dict())
        self.collector.critic.load_state_dict(self.learner.critic.state_dict())

    def _swap(self, bootstrap_obs: Any) -> None:
        """The filled storage goes to the learner, with the observations after its last step
        (``bootstrap_obs``, for the returns); the learner's cleared one to the collector."""
        self.bootstrap_obs = bootstrap_obs
        self.learner.storage, self.collector.storage = (self.collector.storage,
                                                        self.learner.storage)


def train(config: TrainConfig, vehicle: Vehicle, ranges: DomainRanges, out_dir: str | Path,
          seed: int = 0, randomization_source: str | None = None, progress: bool = True,
          device: str = "cpu", start_from: str | Path | None = None) -> TrainResult:
    """Train a policy with ``config`` and export the best one into ``out_dir/policy``.

    A run directory holding ``checkpoint.pt`` resumes from it (same config expected). Else,
    with ``start_from`` (a run directory), the run starts as a new segment of that run: its
    networks, optimiser, env-step count and curve, under this ``config`` (a curriculum step:
    other rewards, ranges or PPO settings); the exported network is the best of this
    segment's own evaluations.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(config.run.torch_threads)
    torch.manual_seed(seed)
    (out / "config.yaml").write_text(yaml.safe_dump(config.to_dict(), sort_keys=False))
    baseline = raw_step_rate(vehicle, config.env.num_envs, config.env.nthread)
    checkpoint = out / CHECKPOINT_FILE
    segment = start_from is not None and not checkpoint.exists()
    env = AtmoEnv(vehicle, config.env, config.reward, ranges, seed=seed)
    venv = RslVecEnv(env, device)
    alg = build_ppo(venv, config.ppo)
    state = {"iteration": 0, "env_steps": 0, "wall_s": 0.0, "best_score": -1.0,
             "best_actor": None, "curve": []}
    source = Path(start_from) / CHECKPOINT_FILE if segment else checkpoint
    if source.exists():
        saved = torch.load(source, weights_only=False, map_location=device)
        alg.load(saved["alg"], None, strict=True)
        state.update(saved["state"])
        if segment:
            _start_segment(state, start_from)
        _rescore(state)
    run_info = {"seed": seed, "randomization": randomization_source or "paper defaults",
                "device": device, "raw_env_steps_per_s": round(baseline)}
    if state.get("started_from"):
        run_info["started_from"] = state["started_from"]
    (out / "run.yaml").write_text(yaml.safe_dump(run_info, sort_keys=False))
    state.setdefault("raw_env_steps_per_s", []).append(round(baseline))
    batch_steps = env.num_envs * config.ppo.horizon
    run = config.run
    metrics_file = (out / "metrics.csv").open("a", newline="")
    metrics_writer: csv.DictWriter | None = None
    bar = tqdm(total=run.max_env_steps, initial=state["env_steps"], unit="step",
               disable=not progress, dynamic_ncols=True)
    start = time.perf_counter() - state["wall_s"]
    by_steps = run.eval_interval_steps > 0
    last = state["curve"][-1] if state["curve"] else None
    next_eval = 0.0 if last is None else (
        last["env_steps"] + run.eval_interval_steps if by_steps
        else last["wall_s"] + run.eval_interval_s)
    obs = venv.get_observations()
    alg.train_mode()
    loop = iteration_loop(alg, venv, config.ppo, seed)
    while True:
        wall = time.perf_counter() - start
        due = state["env_steps"] >= next_eval if by_steps else wall >= next_eval
        # a run resumed at its end (or a segment that starts there) was evaluated at this point
        evaluated = bool(state["curve"]) and state["curve"][-1]["env_steps"] == state["env_steps"]
        if (due or state["env_steps"] >= run.max_env_steps or wall >= run.max_wall_time_s) \
                and not evaluated:
            _evaluate_into(state, alg, vehicle, config, ranges, seed, wall, out,
                           randomization_source)
            next_eval = (state["env_steps"] + run.eval_interval_steps if by_steps
                         else wall + run.eval_interval_s)
        if state["env_steps"] >= run.max_env_steps or wall >= run.max_wall_time_s:
            break
        env.reward_config = config.reward_at(state["iteration"])
        it = loop(obs, config.ppo.horizon)
        obs = it.obs
        state["iteration"] += 1
        state["env_steps"] += it.env_steps
        row = {
            "iteration": state["iteration"], "env_steps": state["env_steps"],
            "wall_s": round(time.perf_counter() - start, 3),
            "steps_per_s": round(batch_steps / (it.collect_s + it.wait_s), 1),
            "collect_steps_per_s": round(batch_steps / it.collect_s, 1),
            "collect_s": round(it.collect_s, 4), "update_s": round(it.update_s, 4),
            "update_wait_s": round(it.wait_s, 4),
            "mean_reward": it.mean_reward,
            "learning_rate": alg.learning_rate,
            "action_std": float(alg.actor.output_std.detach().mean()),
            **{f"loss_{k}": v for k, v in it.losses.items()},
            **it.stats.summary(),
            **{k.removeprefix("/"): v for k, v in it.log.items()},
        }
        if metrics_writer is None:
            header = _metrics_header(out / "metrics.csv")
            metrics_writer = csv.DictWriter(metrics_file, fieldnames=header or list(row),
                                            extrasaction="ignore")
            if not header:
                metrics_writer.writeheader()
        metrics_writer.writerow(row)
        metrics_file.flush()
        bar.update(it.env_steps)
        bar.set_postfix(sps=f"{row['steps_per_s']:.0f}", reward=f"{row['mean_reward']:.4f}",
                        success=f"{row['train_success']:.2f}",
                        tilt=f"{row['train_tilt_deg']:.0f}")
        if state["iteration"] % run.checkpoint_interval == 0:
            state["wall_s"] = time.perf_counter() - start
            _save_checkpoint(checkpoint, alg, state)
    bar.close()
    metrics_file.close()
    loop.close()
    state["wall_s"] = time.perf_counter() - start
    _save_checkpoint(checkpoint, alg, state)
    return _export_best(state, alg, vehicle, config, ranges, seed, out, randomization_source)


def _start_segment(state: dict[str, Any], start_from: str | Path) -> None:
    """Make a run's state the start of a new segment of it: the curve goes on, but no row of
    it holds the segment's best policy yet (``segment_start``: the segment's first row)."""
    state["started_from"] = str(start_from)
    state["segment_start"] = len(state["curve"])
    state["best_row"] = None
    state["best_actor"] = None


def _rescore(state: dict[str, Any]) -> None:
    """Score the curve of a resumed run with the current :func:`quality_score`; the best
    policy keeps its row (``best_row``, or the row of the segment with the highest stored
    score; none before the segment's first evaluation)."""
    curve = state["curve"]
    first = state.get("segment_start", 0)
    best = state.get("best_row")
    if best is None and len(curve) > first:
        best = max(range(first, len(curve)), key=lambda i: curve[i]["score"])
    for row in curve:
        row["score"] = quality_score(row)
    state["best_row"] = best
    state["best_score"] = -1.0 if best is None else curve[best]["score"]


def _evaluate_into(state: dict[str, Any], alg: Any, vehicle: Vehicle, config: TrainConfig,
                   ranges: DomainRanges, seed: int, wall: float, out: Path,
                   randomization_source: str | None) -> None:
    """Periodic deterministic evaluation; a new best policy is exported at once, so a long
    run always has a usable bundle in ``out/policy``."""
    policy = DeterministicPolicy(alg.get_policy()).eval()
    spec = EvalSpec(episodes=config.run.eval_episodes, seed=10_000 + seed + state["iteration"])
    summary = evaluate(policy, vehicle, spec, config.env, ranges).summary
    score = quality_score(summary)
    row = {"wall_s": round(wall, 2), "env_steps": state["env_steps"],
           "iteration": state["iteration"], **{k: summary[k] for k in CURVE_FIELDS[3:7]},
           "score": score}
    state["curve"].append(row)
    _write_curve(state, seed, out)
    tqdm.write(f"eval @ {wall:7.1f} s, {state['env_steps']:>10d} steps: success "
               f"{summary['success_rate']:.3f}, touchdown tilt "
               f"{_figure(summary['touchdown_tilt_deg_mean'], '.1f')} deg, speed "
               f"{_figure(summary['touchdown_speed_mean'], '.2f')} m/s, score {score:.3f}")
    sys.stdout.flush()  # a run logged to a file shows each evaluation when it happens
    if score >= state["best_score"]:
        state["best_score"] = score
        state["best_row"] = len(state["curve"]) - 1
        state["best_actor"] = {k: v.clone() for k, v in alg.get_policy().state_dict().items()}
        if state["iteration"] > 0:
            state["wall_s"] = wall
            _write_bundle(policy, state, vehicle, config, ranges, seed, out,
                          randomization_source, spec, summary)


def _figure(value: float | None, spec: str) -> str:
    """``value`` formatted with ``spec``, or "-" when there is none (no touchdown yet)."""
    return "-" if value is None else format(value, spec)


def _write_curve(state: dict[str, Any], seed: int, out: Path) -> None:
    with (out / CURVE_FILE).open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(CURVE_FIELDS))
        writer.writeheader()
        writer.writerows(state["curve"])
    plot_curves({f"seed {seed}": read_curve(out / CURVE_FILE)},
                (out / CURVE_FILE).with_suffix(".png"))


def _write_bundle(policy: DeterministicPolicy, state: dict[str, Any], vehicle: Vehicle,
                  config: TrainConfig, ranges: DomainRanges, seed: int, out: Path,
                  randomization_source: str | None, spec: EvalSpec,
                  evaluation: dict[str, Any]) -> Path:
    metadata = bundle_metadata(
        vehicle.simulation.control_period, config.env.tilt_rate_min,
        vehicle=vehicle.to_dict(),
        randomization={"source": randomization_source or "paper defaults",
                       **ranges.to_dict()},
        training={"env_steps": state["env_steps"], "iterations": state["iteration"],
                  "wall_time_s": round(state["wall_s"], 1), "seed": seed,
                  "best_eval_score": state["best_score"], "selected": _selected(state),
                  "raw_env_steps_per_s": _median(state.get("raw_env_steps_per_s")),
                  "update_share": _update_share(out),
                  "curve": state["curve"], "config": config.to_dict()},
        evaluation={"episodes": spec.episodes, "push": spec.push, "randomize": spec.randomize,
                    "deterministic": True, "seed": spec.seed, **evaluation},
    )
    return export_bundle(policy, out / BUNDLE_DIR, metadata)


def _median(values: list[float] | None) -> float | None:
    """The median of ``values`` (None when there are none)."""
    return float(np.median(values)) if values else None


def _metrics_header(path: Path) -> list[str]:
    """The columns of an existing ``metrics.csv`` (a resumed run keeps them), else []."""
    with path.open(newline="") as f:
        return next(csv.reader(f), [])


def _update_share(out: Path) -> float | None:
    """The PPO update's share of the training wall time so far (collection plus the time spent
    in the update and not collecting, from ``metrics.csv``; periodic evaluations excluded).
    Rows written before ``update_wait_s`` existed count their ``update_s``."""
    try:
        with (out / "metrics.csv").open() as f:
            rows = list(csv.DictReader(f))
        collect = sum(float(r["collect_s"]) for r in rows)
        update = sum(float(r.get("update_wait_s") or r["update_s"]) for r in rows)
    except (OSError, KeyError, ValueError):
        return None
    return update / (collect + update) if rows else None


def _selected(state: dict[str, Any]) -> dict[str, Any] | None:
    """Where in the run the exported network comes from: the best periodic evaluation's
    wall time (s), env steps and PPO update."""
    if state.get("best_row") is None:
        return None
    row = state["curve"][state["best_row"]]
    return {"wall_s": row["wall_s"], "env_steps": row["env_steps"],
            "iteration": row["iteration"]}


def _save_checkpoint(path: Path, alg: Any, state: dict[str, Any]) -> None:
    """Write the resumable state (networks, optimiser, curve, best actor) atomically: a run
    killed while it writes resumes from the checkpoint before."""
    replace_atomically(path, lambda partial: torch.save({"alg": alg.save(), "state": state},
                                                        partial))


def _export_best(state: dict[str, Any], alg: Any, vehicle: Vehicle, config: TrainConfig,
                 ranges: DomainRanges, seed: int, out: Path,
                 randomization_source: str | None) -> TrainResult:
    actor = alg.get_policy()
    if state["best_actor"] is not None:
        actor.load_state_dict(state["best_actor"])
    policy = DeterministicPolicy(actor).eval()
    spec = EvalSpec(episodes=config.run.final_eval_episodes, seed=20_000 + seed)
    evaluation = evaluate(policy, vehicle, spec, config.env, ranges).summary
    _write_curve(state, seed, out)
    bundle = _write_bundle(policy, state, vehicle, config, ranges, seed, out,
                           randomization_source, spec, evaluation)
    return TrainResult(bundle=bundle, env_steps=state["env_steps"], wall_s=state["wall_s"],
                       evaluation=evaluation, curve=state["curve"])
