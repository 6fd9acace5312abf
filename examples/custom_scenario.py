"""Add your own scenario: a dense-fog variant of the corrective maneuver, as a TOML file and as overrides.

A scenario file holds every key of a shipped one (``scenarios/corrective.toml``; keys, units and ranges in the
README's Scenarios table). Copy a shipped file and edit it; the loader validates every key (an unknown key, a
wrong type or an out-of-range value raises ``ConfigError`` naming the file and the key). Small changes need no
file: ``gym.make(..., scenario={"driver": {"visibility": [50.0, 80.0]}})`` or ``sharedenv study corrective
--set driver.visibility=[50.0,80.0]``.

Run: ``python examples/custom_scenario.py [--out DIR]`` (writes DIR/corrective_dense_fog.toml, default the
current folder, and drives one episode in it); then ``sharedenv study corrective --scenario
DIR/corrective_dense_fog.toml`` runs a study in it.
"""

from __future__ import annotations

import argparse
import re
from importlib import resources
from pathlib import Path

import gymnasium as gym

import sharedenv  # noqa: F401  (registers the envs)
from sharedenv.drivers import ScriptedDriver, load_population
from sharedenv.world.scenario import load_scenario

VISIBILITY = [50.0, 80.0]
"""The new scenario's driver visibility range [m] (shipped corrective: [80, 200])."""


def write_dense_fog(out_dir: Path) -> Path:
    """Copy the shipped corrective scenario, rename it and narrow the driver's visibility (a text edit, as by
    hand); return the new file's path."""
    text = (resources.files("sharedenv") / "_data" / "scenarios" / "corrective.toml").read_text(encoding="utf-8")
    text = re.sub(r'(?m)^name = ".*"', 'name = "corrective_dense_fog"', text)
    text = re.sub(r"(?m)^visibility = \[.*?\]", f"visibility = {VISIBILITY}", text)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "corrective_dense_fog.toml"
    path.write_text(text, encoding="utf-8")
    return path


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("."), help="folder of the new TOML (default: .)")
    parser.add_argument("--duration", type=float, default=None, help="episode length [s] (default: the file's)")
    args = parser.parse_args(argv)
    path = write_dense_fog(args.out)
    from_file = load_scenario(path)                                   # validated
    from_overrides = load_scenario("corrective", overrides={"driver": {"visibility": VISIBILITY}})
    assert from_file.driver == from_overrides.driver                # the same scenario, two ways
    print(f"{path}: {from_file.name}, driver visibility {from_file.driver.visibility} m")

    overrides = {"duration": args.duration} if args.duration is not None else None
    scenario = load_scenario(path, overrides=overrides)
    params = load_population("default")[0]
    env = gym.make("sharedenv/Corrective-v1", scenario=scenario, action_mode="angle")
    driver = ScriptedDriver(params, action_mode="angle")
    obs, info = env.reset(seed=0, options={"driver_arm": params.arm})
    driver.reset(seed=0)
    while True:
        action, _ = driver.predict(obs)
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    spec = env.unwrapped.episode_spec
    env.close()
    print(f"episode: visibility {spec.visibility:.1f} m, {info['kpis']['l']} steps, "
          f"crashed {info['kpis']['crashed']}")
    return {"path": path, "visibility": spec.visibility, "kpis": info["kpis"]}


if __name__ == "__main__":
    main()
