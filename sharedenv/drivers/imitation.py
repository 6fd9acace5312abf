"""Imitation pre-training of surrogate drivers: behaviour cloning with DAgger from the scripted population.

A surrogate that starts from random weights rarely discovers the overtake (a long, risky manoeuvre whose bonus
comes after ≈ 10 s) or the evasion in a short RL run. Pre-training copies them from the scripted drivers
(:class:`sharedenv.drivers.scripted.ScriptedDriver`, whose parameters come from human data, see
``docs/driver-validation.md``):

1. **Demonstrations** (round 0): every driver of the population drives ``episodes`` episodes of the training
   env (same scenario, arbitration and action mode) and ``situation_episodes`` episodes of each of the
   ``situations`` (below); each step stores the surrogate's percept (the raw observation delayed by the
   surrogate's reaction time, except the entries it feels at once, divided by ``OBS_SCALE``: exactly what
   :class:`sharedenv.drivers.surrogate.SurrogateDriver` sees) and the scripted driver's action.
2. **Behaviour cloning**: the policy's mean action (PPO: the Gaussian mean; SAC: tanh of the actor's mean) is
   fitted to the demonstrated actions by mean-squared error, each action component weighted by 1 / the variance
   of its labels (:func:`action_weights`; Adam, minibatches).
3. **DAgger** (Ross, Gordon & Bagnell 2011, AISTATS): for ``dagger_rounds`` rounds the *surrogate* drives while
   the scripted driver rides along on the same observations and labels every step with its own action; the
   labelled states are added to the data set and cloning continues. This teaches the surrogate to recover from
   the states its own errors lead to (plain cloning drifts off the demonstrated states).
4. **Value pre-fit** (PPO only): the value head is fitted to the discounted returns of the last round's
   episodes in the training env, so that an RL fine-tune starts with a critic that does not undo the cloned
   policy.

**Situations**: the driver-validation situations (:data:`sharedenv.drivers.validation.SITUATIONS`: clear
weather, lane keeping without traffic, passing with and without oncoming traffic) are outside the training
scenario (fog, the truck, timed oncoming cars); a clone that never saw them leaves the road in them, so the
human-likeness statistics cannot be measured. Driving them in every round (on seeds of their own, not the
validation's) puts them inside the clone's training distribution.

**Percept.** The scripted driver delays only its visual steering loop; its arm loop (wheel angle, felt torque)
acts on the current observation. A surrogate that perceived the wheel angle 0.2 s late too could not copy that
inner loop: its clones weaved across both lanes with a growing ±2-3 m oscillation and left the road after
passing (the surrogate's :data:`~sharedenv.drivers.wrappers.PROPRIOCEPTIVE` entries are therefore felt at
once, ``TrainConfig.delay_proprioception = False``).

**Plant.** Every episode runs with the env's default arm impedance, the one a surrogate drives with in a study
(the demonstrators' own arms differ; the label is the demonstrator's action in the surrogate's plant).

One modelling choice of the demonstrators, the same in every condition: they get no overtake cue
(``DriverParams.overtake_delay = 0``; the study's scripted drivers wait for the scenario's cue
``EpisodeSpec.overtake_time``, which the observation does not carry). A demonstrator therefore starts an
overtake as soon as the lead is worth passing and its gap acceptance allows, a function of what it perceives,
which a memoryless policy can learn.

Everything is seeded (episode seeds ``SeedSequence([seed, round, driver, episode])``, a situation's with its
index appended; torch through ``torch.manual_seed``): two runs with one seed give identical parameters.
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from sharedenv.drivers.scripted import DriverParams, ScriptedDriver
from sharedenv.drivers.wrappers import OBS_SCALE, ObservationDelay, delay_steps
from sharedenv.validation import ConfigError, check_fields, ranged

__all__ = ["ADAM_FOREACH", "ImitationParams", "Demonstrations", "LeanPolicy", "collect", "action_weights", "clone",
           "fit_value", "pretrain", "progress_bar"]

ADAM_FOREACH: dict[str, Any] = {"foreach": True}
"""Adam keyword arguments of every optimizer of the training code (cloning, value fit, PPO, SAC): the
multi-tensor step, which on the CPU runs the one-tensor step's operations tensor by tensor (the same bits,
tested in tests/drivers/test_imitation_collect.py) with one Python call per step instead of one per tensor."""


@dataclasses.dataclass(frozen=True)
class ImitationParams:
    """Imitation pre-training (the ``[imitation]`` table of a training TOML; see the module docstring)."""

    population: str = ""
    """Scripted population to imitate (shipped name or TOML path; "" = no pre-training: RL from scratch)."""
    drivers: int = ranged(0, 0, 10_000)
    """Use the first n drivers of the population (0: all) [-]."""
    episodes: int = ranged(4, 1, 10_000)
    """Demonstration episodes per driver and round in the training scenario [-]."""
    situations: tuple[str, ...] = ()
    """Driver-validation situations (:data:`sharedenv.drivers.validation.SITUATIONS`, of the training use case)
    that every round also drives, so that the clone has seen them (module docstring, "Situations") [-]."""
    situation_episodes: int = ranged(2, 1, 10_000)
    """Episodes per driver, round and situation [-]."""
    dagger_rounds: int = ranged(2, 0, 100)
    """DAgger rounds after the demonstrations [-]."""
    epochs: int = ranged(20, 1, 10_000)
    """Cloning passes over the data after each round [-]."""
    batch_size: int = ranged(256, 1, 1_000_000)
    """Minibatch size [samples]."""
    learning_rate: float = ranged(1e-3, 0.0, 1.0, low_open=True)
    """Adam step size of cloning and of the value pre-fit [-]."""
    balance: bool = False
    """Weight each action component's squared error by 1 / the variance of its labels (:func:`action_weights`;
    False: the plain MSE; the shipped surrogate recipes set it)."""
    value_epochs: int = ranged(10, 0, 10_000)
    """Passes of the value pre-fit (PPO; 0 = none) [-]."""
    gamma: float = ranged(0.99, 0.0, 1.0)
    """Discount of the value pre-fit's returns (use the PPO gamma) [-]."""
    weight_decay: float = ranged(1e-5, 0.0, 1.0)
    """Adam weight decay [-]."""

    def __post_init__(self) -> None:
        check_fields(self)
        if not isinstance(self.population, str):
            raise TypeError(f"ImitationParams.population = {self.population!r}: expected a name or path")
        if not isinstance(self.situations, tuple) or not all(isinstance(x, str) and x for x in self.situations):
            raise ConfigError(f"ImitationParams.situations = {self.situations!r}: expected a list of names")


@dataclasses.dataclass
class Demonstrations:
    """The labelled data set: percepts (scaled, delayed), the scripted actions, and per-step returns."""

    obs: list[np.ndarray] = dataclasses.field(default_factory=list)
    actions: list[np.ndarray] = dataclasses.field(default_factory=list)
    returns: list[np.ndarray] = dataclasses.field(default_factory=list)
    episodes: int = 0

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        return np.concatenate(self.obs).astype(np.float32), np.concatenate(self.actions).astype(np.float32)

    @property
    def steps(self) -> int:
        return int(sum(len(a) for a in self.actions))

    def extend(self, other: Demonstrations) -> None:
        """Append the episodes of ``other``."""
        self.obs.extend(other.obs)
        self.actions.extend(other.actions)
        self.returns.extend(other.returns)
        self.episodes += other.episodes


def _episode_seed(seed: int, round_: int, driver: int, episode: int, stream: int = 0) -> int:
    key = [seed, round_, driver, episode] + ([stream] if stream else [])
    return int(np.random.SeedSequence(key).generate_state(1)[0])


def _discounted(rewards: Sequence[float], gamma: float) -> np.ndarray:
    out = np.zeros(len(rewards), np.float32)
    acc = 0.0
    for i in range(len(rewards) - 1, -1, -1):
        acc = float(rewards[i]) + gamma * acc
        out[i] = acc
    return out


def collect(env: Any, drivers: Sequence[DriverParams], episodes: int, reaction_time: float, seed: int,
            round_: int = 0, learner: Any = None, gamma: float = 0.99, stream: int = 0,
            undelayed: tuple[int, ...] = (), lanes: Sequence[Any] = (),
            on_episode: Callable[[], Any] | None = None) -> Demonstrations:
    """One round of labelled episodes on ``env`` (a raw sharedenv env, not wrapped).

    ``learner`` None: the scripted drivers drive (demonstrations). Otherwise ``learner.predict(percept)``
    drives and the scripted driver, fed the same observations, labels each step (DAgger). The env keeps its
    default arm impedance (the one a surrogate drives in a study), whatever the demonstrator's own arm.
    ``stream`` > 0 gives another env (a validation situation) episode seeds of its own. ``undelayed``: percept
    entries not delayed by the reaction time (:class:`~sharedenv.drivers.wrappers.ObservationDelay`).

    ``lanes``: further envs of the same scenario. With a learner that has ``predict_batch``, the episodes then
    run in lock step on ``env`` and ``lanes`` (one episode per env; a finished env takes the next episode) and
    the learner is asked once per step for all of them. The episodes, their seeds and their order in the result
    are those of the one-env run; only the learner's batched forward pass may round differently (≈ 1e-6) from
    its one-row passes, so the learner's trajectories are not bit-identical to the one-env run's.

    ``on_episode()`` is called as each episode ends (a progress bar's tick).
    """
    jobs = [(di, ep) for di in range(len(drivers)) for ep in range(episodes)]
    envs = [env, *lanes]
    tick = on_episode or _nothing
    if learner is not None and len(envs) > 1 and hasattr(learner, "predict_batch"):
        runs = _lock_step(envs, jobs, drivers, reaction_time, seed, round_, learner, stream, undelayed, tick)
    else:
        runs = []
        for di, ep in jobs:
            runs.append(_run_episode(_Episode(env, drivers[di], reaction_time,
                                              _episode_seed(seed, round_, di, ep, stream), undelayed), learner))
            tick()
    data = Demonstrations()
    for seen, labels, rewards in runs:
        data.obs.append(np.asarray(seen, np.float32))
        data.actions.append(np.asarray(labels, np.float32).reshape(len(labels), -1))
        data.returns.append(_discounted(rewards, gamma))
        data.episodes += 1
    return data


class _Episode:
    """One labelled episode in progress on ``env``: the scripted labeller, the percept line and the records."""

    def __init__(self, env: Any, params: DriverParams, reaction_time: float, seed: int,
                 undelayed: tuple[int, ...]) -> None:
        base = env.unwrapped
        self.env = env
        self.line = ObservationDelay(delay_steps(reaction_time, base.plant_config.rates.control_dt), undelayed)
        self.obs, _ = env.reset(seed=seed)
        self.expert = ScriptedDriver(dataclasses.replace(params, overtake_delay=0.0), action_mode=base.action_mode,
                                     dt=base.plant_config.rates.control_dt, driver_input=base.driver_input,
                                     overtake=base.episode_spec.truck_enabled)
        self.expert.reset(seed)
        self.percept = self.line.reset(self.obs.astype(np.float32)) / OBS_SCALE
        self.seen: list[np.ndarray] = []
        self.labels: list[np.ndarray] = []
        self.rewards: list[float] = []

    def label(self) -> np.ndarray:
        """Record the current percept and the scripted driver's action for it; return that action."""
        label, _ = self.expert.predict(self.obs, deterministic=True)
        self.seen.append(self.percept)
        self.labels.append(label)
        return label  # type: ignore[no-any-return]

    def step(self, action: np.ndarray) -> bool:
        """Apply ``action``; True when the episode has ended."""
        self.obs, reward, terminated, truncated, _ = self.env.step(np.asarray(action, np.float32))
        self.rewards.append(float(reward))
        self.percept = self.line.push(self.obs.astype(np.float32)) / OBS_SCALE
        return bool(terminated or truncated)

    def records(self) -> tuple[list[np.ndarray], list[np.ndarray], list[float]]:
        return self.seen, self.labels, self.rewards


def _run_episode(episode: _Episode, learner: Any) -> tuple[list[np.ndarray], list[np.ndarray], list[float]]:
    """Drive one episode to its end: the scripted driver (``learner`` None) or the learner."""
    while True:
        label = episode.label()
        action = label if learner is None else learner.predict(episode.percept, deterministic=True)[0]
        if episode.step(action):
            return episode.records()


def _lock_step(envs: Sequence[Any], jobs: list[tuple[int, int]], drivers: Sequence[DriverParams],
               reaction_time: float, seed: int, round_: int, learner: Any, stream: int,
               undelayed: tuple[int, ...], tick: Callable[[], Any]
               ) -> list[tuple[list[np.ndarray], list[np.ndarray], list[float]]]:
    """The learner's episodes ``jobs`` (driver, episode) on all ``envs`` at once (see :func:`collect`)."""
    pending = iter(range(len(jobs)))
    done: dict[int, tuple[list[np.ndarray], list[np.ndarray], list[float]]] = {}

    def start(env: Any) -> tuple[int, _Episode] | None:
        j = next(pending, None)
        if j is None:
            return None
        di, ep = jobs[j]
        return j, _Episode(env, drivers[di], reaction_time, _episode_seed(seed, round_, di, ep, stream), undelayed)

    running = [r for r in (start(env) for env in envs) if r is not None]
    while running:
        for _, episode in running:
            episode.label()
        actions = learner.predict_batch(np.stack([episode.percept for _, episode in running]))
        still = []
        for (j, episode), action in zip(running, actions, strict=True):
            if not episode.step(action):
                still.append((j, episode))
                continue
            done[j] = episode.records()
            tick()
            nxt = start(episode.env)
            if nxt is not None:
                still.append(nxt)
        running = still
    return [done[j] for j in range(len(jobs))]


def _mean_action(policy: Any, obs: Any) -> Any:
    """The policy's deterministic action before clipping: PPO's Gaussian mean, SAC's squashed actor mean."""
    import torch

    if hasattr(policy, "mlp_extractor"):           # SB3 ActorCriticPolicy (PPO)
        latent = policy.mlp_extractor.forward_actor(policy.extract_features(obs, policy.pi_features_extractor))
        return policy.action_net(latent)
    actor = policy.actor                            # SB3 SACPolicy
    return torch.tanh(actor.mu(actor.latent_pi(actor.extract_features(obs, actor.features_extractor))))


def _batches(n: int, batch_size: int, generator: Any) -> Any:
    import torch

    order = torch.randperm(n, generator=generator)
    return (order[i:i + batch_size] for i in range(0, n, batch_size))


def _nothing() -> None:
    """No progress to report."""


def _minimise(opt: Any, loss_of: Any, n: int, epochs: int, batch_size: int, generator: Any,
              on_epoch: Callable[[], Any] | None = None) -> float:
    """``epochs`` passes of minibatch steps of ``opt`` on ``loss_of(indices)`` over n samples (shuffled by the
    seeded ``generator``), ``on_epoch()`` after each; returns the last epoch's mean loss."""
    loss_sum = 0.0
    for _ in range(epochs):
        loss_sum, count = 0.0, 0
        for idx in _batches(n, batch_size, generator):
            loss = loss_of(idx)
            opt.zero_grad()
            loss.backward()
            opt.step()
            loss_sum += float(loss.detach()) * len(idx)
            count += len(idx)
        loss_sum /= max(count, 1)
        if on_epoch is not None:
            on_epoch()
    return loss_sum


def action_weights(actions: np.ndarray, balance: bool = True) -> np.ndarray:
    """Per-component weights of the cloning MSE: 1 / the variance of that component's labels (``balance``),
    so that each action component (steering, pedal) counts in units of its own spread, whatever the action
    scaling (DriverInputParams); else ones."""
    if not balance:
        return np.ones(actions.shape[1], np.float32)
    return (1.0 / np.maximum(actions.var(axis=0), 1e-8)).astype(np.float32)


def clone(policy: Any, data: Demonstrations, params: ImitationParams, generator: Any,
          on_epoch: Callable[[], Any] | None = None) -> float:
    """Fit the policy's mean action to the labels (MSE weighted per component, :func:`action_weights`);
    returns the last epoch's mean loss (``on_epoch()`` after each pass)."""
    import torch

    obs_np, act_np = data.arrays()
    obs, act = torch.as_tensor(obs_np), torch.as_tensor(act_np)
    weight = torch.as_tensor(action_weights(act_np, params.balance))
    modules = [policy.mlp_extractor, policy.action_net] if hasattr(policy, "mlp_extractor") else [
        policy.actor.latent_pi, policy.actor.mu]
    weights = [p for m in modules for p in m.parameters()]
    opt = torch.optim.Adam(weights, lr=params.learning_rate, weight_decay=params.weight_decay,
                           **ADAM_FOREACH)
    return _minimise(opt, lambda idx: torch.mean(weight * (_mean_action(policy, obs[idx]) - act[idx]) ** 2),
                     len(obs), params.epochs, params.batch_size, generator, on_epoch)


def fit_value(policy: Any, data: Demonstrations, params: ImitationParams, generator: Any,
              on_epoch: Callable[[], Any] | None = None) -> float:
    """Fit a PPO policy's value head to the discounted returns (MSE); returns the last epoch's mean loss
    (``on_epoch()`` after each pass)."""
    import torch

    obs = torch.as_tensor(np.concatenate(data.obs).astype(np.float32))
    ret = torch.as_tensor(np.concatenate(data.returns).astype(np.float32))
    weights = list(policy.mlp_extractor.value_net.parameters()) + list(policy.value_net.parameters())
    opt = torch.optim.Adam(weights, lr=params.learning_rate, **ADAM_FOREACH)
    return _minimise(opt, lambda idx: torch.mean((policy.predict_values(obs[idx]).reshape(-1) - ret[idx]) ** 2),
                     len(obs), params.value_epochs, params.batch_size, generator, on_epoch)


class LeanPolicy:
    """An SB3 policy's deterministic actions at less cost: the learner of :func:`collect` (given the scaled,
    delayed percept) and the driving and evaluated policy of ``sharedenv train-arbitration``.

    A PPO policy is evaluated as its Gaussian mean clipped to the action space, which is what its
    ``predict(deterministic=True)`` returns bit for bit, without SB3's per-call preprocessing (≈ 2.5× cheaper
    per step); other policies go through ``predict``."""

    def __init__(self, policy: Any) -> None:
        self.policy = policy
        space = policy.action_space
        self._direct = hasattr(policy, "mlp_extractor") and not policy.squash_output
        self._low, self._high = space.low, space.high
        self._shape = space.shape

    def predict(self, percept: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, None]:
        if not (self._direct and deterministic):
            action, _ = self.policy.predict(percept, deterministic=deterministic)
            return np.asarray(action, np.float32), None
        return self.predict_batch(percept.reshape(1, -1))[0], None

    def predict_batch(self, percepts: np.ndarray) -> np.ndarray:
        """Deterministic actions (k, action dims) for the percepts (k, observation dims)."""
        if not self._direct:
            action, _ = self.policy.predict(percepts, deterministic=True)
            return np.asarray(action, np.float32).reshape(len(percepts), *self._shape)
        import torch

        with torch.no_grad():
            mean = _mean_action(self.policy, torch.as_tensor(percepts)).numpy()
        return np.clip(mean.reshape(len(percepts), *self._shape), self._low, self._high)


def progress_bar(total: int, desc: str, enabled: bool, unit: str = "task") -> Any:
    """A tqdm bar on stderr (a disabled one, whose updates cost nothing, when not ``enabled``)."""
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit=unit, disable=not enabled, dynamic_ncols=True, file=sys.stderr)


def pretrain(policy: Any, env: Any, drivers: Sequence[DriverParams], params: ImitationParams,
             reaction_time: float, seed: int, situation_envs: Sequence[Any] = (),
             undelayed: tuple[int, ...] = (), lanes: Sequence[Sequence[Any]] = (),
             progress: bool = False) -> dict[str, Any]:
    """Demonstrations, cloning, DAgger rounds and the value pre-fit (module docstring) on ``policy`` in place.

    ``situation_envs``: raw envs of further situations (``params.situations``) where every round also drives
    ``params.situation_episodes`` episodes per driver. ``lanes``: for ``env`` and each situation env in turn,
    further envs of its scenario on which the DAgger rounds run their episodes in lock step (:func:`collect`).
    ``progress``: a progress bar on stderr over the episodes driven and the cloning and value-fit passes (the
    results are the same without it). Returns a summary per round (episodes, samples, cloning loss, the
    learner's mean return in the training env) for the metadata.
    """
    import torch

    generator = torch.Generator().manual_seed(seed)
    value_epochs = params.value_epochs if hasattr(policy, "mlp_extractor") else 0
    per_round = len(drivers) * (params.episodes + len(situation_envs) * params.situation_episodes) + params.epochs
    n_rounds = params.dagger_rounds + 1
    bar = progress_bar(n_rounds * per_round + value_epochs, "imitation", progress)

    def one_round(r: int, learner: Any) -> tuple[Demonstrations, Demonstrations]:
        """(the training env's episodes, all episodes of the round)."""
        bar.set_description(f"imitation, round {r + 1}/{n_rounds}: driving")
        kw = {"learner": learner, "gamma": params.gamma, "undelayed": undelayed, "on_episode": bar.update}
        main = collect(env, drivers, params.episodes, reaction_time, seed, r, lanes=lane_of(0), **kw)
        out = Demonstrations()
        out.extend(main)
        for k, extra in enumerate(situation_envs, start=1):
            out.extend(collect(extra, drivers, params.situation_episodes, reaction_time, seed, r, stream=k,
                               lanes=lane_of(k), **kw))
        bar.set_description(f"imitation, round {r + 1}/{n_rounds}: cloning")
        return main, out

    def lane_of(k: int) -> Sequence[Any]:
        return lanes[k] if k < len(lanes) else ()

    def cloned(data: Demonstrations) -> float:
        loss = clone(policy, data, params, generator, bar.update)
        bar.set_postfix_str(f"loss {loss:.4g}")
        return loss

    with bar:
        policy.set_training_mode(True)
        last, data = one_round(0, None)
        rounds = [{"round": 0, "episodes": data.episodes, "samples": data.steps, "loss": cloned(data)}]
        for r in range(1, params.dagger_rounds + 1):
            policy.set_training_mode(False)
            last, new = one_round(r, LeanPolicy(policy))
            policy.set_training_mode(True)
            data.extend(new)
            rounds.append({"round": r, "episodes": new.episodes, "samples": data.steps,
                           "learner_mean_discounted_return": float(np.mean([x[0] for x in last.returns])),
                           "loss": cloned(data)})
        value_loss = None
        if value_epochs > 0:
            bar.set_description("imitation: value pre-fit")
            value_loss = fit_value(policy, last, params, generator, bar.update)
        policy.set_training_mode(False)
    return {"rounds": rounds, "value_loss": value_loss, "drivers": [d.name for d in drivers]}
