"""Observation wrappers for RL surrogate drivers: a perception-reaction delay and a fixed scaling.

A surrogate driver perceives the world late: :class:`ReactionDelay` returns the observation of
``round(reaction_time / control_dt)`` steps ago (at the start of an episode the first observation is repeated,
as if the driver had been looking at the same scene before). The delay is exact and deterministic (no random
draw); the per-driver randomness of reaction times (Green 2000, ``sharedenv.drivers.population``) enters by
giving each surrogate its own ``reaction_time``.

:class:`ScaledObservation` divides the observation by fixed, documented scales (:data:`OBS_SCALE`) so that an
MLP sees inputs of order one. Fixed scales (instead of SB3's running VecNormalize) keep a trained policy a
pure function of the observation: nothing but the zip file is needed to drive.

:class:`ObservationDelay` is the plain ring buffer both the wrapper and
:class:`sharedenv.drivers.surrogate.SurrogateDriver` use, so a shipped surrogate sees exactly what it saw in
training.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from sharedenv.observation import N_VEHICLE_SLOTS, OBS_SIZE, STEERING_ANGLE, STEERING_RATE, TORQUE_FELT

__all__ = ["OBS_SCALE", "CONTROL_DT", "PROPRIOCEPTIVE", "delay_steps", "ObservationDelay", "ReactionDelay",
           "ScaledObservation"]

CONTROL_DT = 0.05
"""The env's control period (RateParams.control_dt) [s]."""

_EGO_SCALE = [1.75, 0.1, 0.3, 30.0, 1.0, 2.0, 5.0, 0.005, 0.005, 300.0]
"""e_y [m], e_psi [rad], yaw rate [rad/s], speed [m/s], wheel angle [rad], wheel rate [rad/s], torque felt
[N·m], curvature near/far [1/m], visibility [m]: typical magnitudes in the two scenarios."""
_SLOT_SCALE = [1.0, 100.0, 3.5, 30.0, 2.0, 10.0]
"""present [-], ds [m], l [m], dv [m/s], vl [m/s], length [m]."""

PROPRIOCEPTIVE: tuple[int, ...] = (STEERING_ANGLE, STEERING_RATE, TORQUE_FELT)
"""Observation entries the driver feels through the hands on the wheel (wheel angle and rate, the automation's
torque) rather than sees. A surrogate that does not delay them (``undelayed``) perceives them at once, as the
scripted driver's arm loop does (:class:`sharedenv.drivers.scripted.ScriptedDriver` delays only its visual
steering loop): the stretch reflexes of the arm respond within ≈ 30-50 ms (Abbink, Mulder & Boer 2012), below
one 50 ms control step, while the visual reaction time is 0.1-0.2 s."""

OBS_SCALE = np.array(_EGO_SCALE + _SLOT_SCALE * N_VEHICLE_SLOTS, dtype=np.float32)
"""Divisors of the 28 observation entries (sharedenv.observation layout) seen by surrogate policies."""
assert OBS_SCALE.shape == (OBS_SIZE,)


def delay_steps(reaction_time: float, dt: float = CONTROL_DT) -> int:
    """The delay in control steps, ``round(reaction_time / dt)``; ValueError if negative or not finite."""
    if not np.isfinite(reaction_time) or reaction_time < 0.0:
        raise ValueError(f"reaction_time = {reaction_time!r}: expected a finite number >= 0 [s]")
    return int(round(reaction_time / dt))


class ObservationDelay:
    """A fixed delay line: ``push(obs)`` returns the observation pushed ``steps`` calls earlier.

    ``reset(obs)`` fills the line with ``obs`` (so the first ``steps`` outputs repeat the first observation).
    The entries listed in ``undelayed`` (e.g. :data:`PROPRIOCEPTIVE`) are returned as pushed, without delay.
    """

    def __init__(self, steps: int, undelayed: tuple[int, ...] = ()) -> None:
        if steps < 0:
            raise ValueError(f"steps = {steps}: expected >= 0")
        self.steps = int(steps)
        self.undelayed = np.asarray(undelayed, dtype=np.intp)
        self._buf: np.ndarray | None = None
        self._head = 0

    def reset(self, obs: np.ndarray) -> np.ndarray:
        """Start an episode with ``obs`` as the whole history; return the (delayed) observation to act on."""
        obs = np.asarray(obs)
        self._buf = np.repeat(obs[None, :], self.steps + 1, axis=0)
        self._head = 0
        return obs.copy()

    def push(self, obs: np.ndarray) -> np.ndarray:
        """Record ``obs`` and return the observation of ``steps`` pushes ago."""
        if self._buf is None:
            return self.reset(obs)
        if self.steps == 0:
            return np.array(obs, copy=True)
        buf = self._buf
        buf[self._head] = obs
        self._head = (self._head + 1) % buf.shape[0]
        out = buf[self._head].copy()       # the oldest entry = ``steps`` pushes before the newest
        if self.undelayed.size:
            out[self.undelayed] = np.asarray(obs)[self.undelayed]
        return out


class ReactionDelay(gym.Wrapper[np.ndarray, np.ndarray, np.ndarray, np.ndarray]):
    """Delay the observation by the driver's reaction time (``round(reaction_time / dt)`` steps, exactly;
    the entries in ``undelayed`` not at all).

    Like :class:`gymnasium.ObservationWrapper` but stateful: ``reset`` primes the delay line with the first
    observation. Rewards, terminations and infos are not delayed (they are the env's, not the driver's percept).
    """

    def __init__(self, env: gym.Env[np.ndarray, np.ndarray], reaction_time: float,
                 dt: float = CONTROL_DT, undelayed: tuple[int, ...] = ()) -> None:
        super().__init__(env)
        self.reaction_time = float(reaction_time)
        self.delay = ObservationDelay(delay_steps(reaction_time, dt), undelayed)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        return self.delay.reset(obs), info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, Any, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self.delay.push(obs), reward, terminated, truncated, info


class ScaledObservation(gym.ObservationWrapper[np.ndarray, np.ndarray, np.ndarray]):
    """Divide the observation by :data:`OBS_SCALE` (a fixed, stateless normalisation)."""

    def __init__(self, env: gym.Env[np.ndarray, np.ndarray]) -> None:
        super().__init__(env)
        space = env.observation_space
        assert isinstance(space, gym.spaces.Box)
        self.observation_space = gym.spaces.Box(space.low / OBS_SCALE, space.high / OBS_SCALE, dtype=np.float32)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        return (np.asarray(observation, dtype=np.float32) / OBS_SCALE).astype(np.float32)
