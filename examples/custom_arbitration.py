"""Add your own arbitration: a gap-scheduled authority, run through the corrective env and compared.

An arbitration is any object with ``reset()`` and ``decide(ctx) -> ArbitrationDecision``
(``sharedenv/control/arbitration/base.py``). Every 50 ms the env passes an ``ArbitrationContext``: ``t`` [s],
``e_y`` / ``e_y_rate`` (lateral error to the right-lane centre, + left) [m, m/s], ``dtc_oncoming`` (distance to
the oncoming car, inf when none is sensed) [m], ``rel_speed_oncoming`` [m/s], ``torque_driver`` [N·m],
``ego_prediction`` / ``others_prediction`` ((N+1, 2) arrays of (s, l) [m], only built when the class says
``uses_predictions = True``) and ``horizon`` (N, the NMPC's stages). The decision holds ``authority`` λ [N·m]
(the NMPC's torque bound), ``ey_lower`` / ``ey_upper`` ((N+1,) lateral bounds per NMPC stage [m]) and ``mode``
(one of "assist", "intervene", "manual", "evade").

Run: ``python examples/custom_arbitration.py`` (one 40 s episode per arbitration; ``--duration 5`` for a short
one).
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import sharedenv  # noqa: F401  (registers the envs)
from sharedenv.control.arbitration.base import DEFAULT_BOUNDS, ArbitrationContext, ArbitrationDecision
from sharedenv.drivers import ScriptedDriver, load_population


class GapArbitration:
    """λ grows linearly from ``low`` to ``high`` N·m as the oncoming car's distance falls from ``far`` to ``near``
    metres while the ego is out of its lane (e_y > 0.5 m): stronger support the closer the conflict."""

    uses_predictions = False          # decide() never reads ctx.ego_prediction / ctx.others_prediction

    def __init__(self, low: float = 2.0, high: float = 8.0, near: float = 40.0, far: float = 150.0) -> None:
        self.low, self.high, self.near, self.far = low, high, near, far

    def reset(self) -> None:
        """Called at every env reset (this arbitration keeps no state)."""

    def decide(self, ctx: ArbitrationContext) -> ArbitrationDecision:
        lower, upper = DEFAULT_BOUNDS["corrective"]
        n = ctx.horizon + 1
        if ctx.e_y <= 0.5 or ctx.dtc_oncoming >= self.far:
            return ArbitrationDecision(self.low, np.full(n, lower), np.full(n, upper), "assist")
        share = (self.far - max(ctx.dtc_oncoming, self.near)) / (self.far - self.near)
        return ArbitrationDecision(self.low + share * (self.high - self.low), np.full(n, lower), np.full(n, upper),
                                   "intervene")


def run(arbitration: object, duration: float | None, seed: int = 0) -> dict:
    """One episode of driver D1 of the default population; returns ``info["kpis"]``."""
    params = load_population("default")[0]
    scenario = {"duration": duration} if duration is not None else None
    env = gym.make("sharedenv/Corrective-v1", arbitration=arbitration, action_mode="angle", scenario=scenario)
    driver = ScriptedDriver(params, action_mode="angle")
    obs, info = env.reset(seed=seed, options={"driver_arm": params.arm})
    driver.reset(seed=seed)
    while True:
        action, _ = driver.predict(obs)
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            env.close()
            return info["kpis"]


def main(argv: list[str] | None = None) -> dict[str, dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=None, help="episode length [s] (default: the scenario's)")
    parser.add_argument("--seed", type=int, default=0, help="episode seed (default: 0)")
    args = parser.parse_args(argv)
    results = {name: run(arb, args.duration, args.seed)
               for name, arb in (("fuzzy", "fuzzy"), ("gap", GapArbitration()))}
    for name, k in results.items():
        print(f"{name:>5}: {k['l']} steps, return {k['r']:.2f}, mean authority {k['authority_mean']:.2f} N·m, "
              f"crashed {k['crashed']}, road departure {k['road_departure']}")
    return results


if __name__ == "__main__":
    main()
