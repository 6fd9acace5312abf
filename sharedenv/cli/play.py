"""``sharedenv play``: drive a scenario yourself in real time.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from sharedenv.cli.main import int_at_least
from sharedenv.config import ACTION_MODES, USE_CASES
from sharedenv.drivers.base import BaseDriver
from sharedenv.drivers.human import (
    JoystickDriver,
    JoystickMapping,
    KeyboardDriver,
    RealTimePacer,
    SessionLog,
    _print_kpis,
    _pygame,
    run_session,
)
from sharedenv.episode_log import EpisodeLog

__all__ = ["add_parser"]

def _play(args: argparse.Namespace) -> int:
    import gymnasium as gym

    import sharedenv  # noqa: F401  (registers the envs)
    from sharedenv.config import ENV_IDS
    from sharedenv.validation import ConfigError as _ConfigError

    env_id = ENV_IDS[args.use_case]
    pg = _pygame()
    pg.display.init()  # no pg.init(): the audio subsystem is not needed (and fails on machines without sound)
    driver: BaseDriver
    try:
        if args.device == "keyboard":
            driver = KeyboardDriver(action_mode=args.action_mode, use_key_state=True)
        else:
            mapping = JoystickMapping(axis=args.axis, deadzone=args.deadzone, gain=args.gain, invert=args.invert)
            pedal = None
            if args.pedal_axis is not None:     # pygame's y axis is −1 up; the mapping's default sign gives + up
                pedal = JoystickMapping(axis=args.pedal_axis, deadzone=args.deadzone)
            driver = JoystickDriver(mapping=mapping, action_mode=args.action_mode, pedal_mapping=pedal)
        kwargs: dict[str, Any] = {"action_mode": args.action_mode, "render_mode": "human"}
        if args.arbitration:
            kwargs["arbitration"] = args.arbitration
        if args.scenario:
            kwargs["scenario"] = args.scenario
        env = gym.make(env_id, **kwargs)
    except (RuntimeError, ValueError, _ConfigError) as exc:
        print(f"sharedenv play: error: {exc}", file=sys.stderr)
        return 2
    pedal_help = "; UP / DOWN (or the pedal axis) accelerate / brake" if args.action_mode.endswith("+pedal") else ""
    print(f"{env_id}: {args.device}; arrows / stick steer{pedal_help}, P pauses, ESC quits")
    log = SessionLog({"env_id": env_id, "device": args.device, "action_mode": args.action_mode,
                      "arbitration": args.arbitration, "scenario": args.scenario})
    try:
        run_session(env, driver, RealTimePacer(0.05), max_steps=args.max_steps, seed=args.seed, log=log)
    except KeyboardInterrupt:  # keep what was driven
        episode = getattr(env.unwrapped, "episode_log", None)
        log.episode = episode if isinstance(episode, EpisodeLog) else None
        print("interrupted")
    finally:
        env.close()
    if args.out:
        print(f"session log: {log.save(args.out)}")
    _print_kpis(log)
    return 0


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``sharedenv play corrective|evasive``."""
    p = subparsers.add_parser("play", help="drive a scenario yourself in real time (keyboard, gamepad)",
                              description="Drive a scenario in real time with the automation in the loop.")
    p.add_argument("use_case", choices=USE_CASES, help="the env: corrective (overtaking in fog) or evasive "
                   "(a motorcycle invades the lane)")
    p.add_argument("--device", choices=("keyboard", "joystick"), default="keyboard",
                   help="input device: keyboard (arrow keys) or joystick (gamepad, steering wheel)")
    p.add_argument("--arbitration", default=None, metavar="NAME",
                   help="manual | baseline | fixed:4.0 | fuzzy | rules (default: the env's, fuzzy / rules)")
    p.add_argument("--action-mode", choices=ACTION_MODES, default="angle",
                   help="angle | torque, or angle+pedal | torque+pedal (UP/W accelerate, DOWN/S brake; joystick: "
                        "--pedal-axis)")
    p.add_argument("--scenario", default=None, metavar="NAME|PATH",
                   help="scenario name or TOML path (default: the use case's)")
    p.add_argument("--seed", type=int_at_least(0), default=0, metavar="S",
                   help="episode seed (traffic and event timing)")
    p.add_argument("--out", default=None, metavar="NPZ",
                   help="session log file (.npz); the episode log goes next to it (default: none saved)")
    p.add_argument("--max-steps", type=int_at_least(1), default=None, metavar="N",
                   help="stop after N steps of 50 ms (default: the scenario's end)")
    p.add_argument("--axis", type=int, default=0, metavar="K", help="joystick axis that steers")
    p.add_argument("--pedal-axis", type=int, default=None, metavar="K",
                   help="joystick axis of the pedal in the +pedal modes (up = accelerator; default: none, the ACC "
                        "drives)")
    p.add_argument("--deadzone", type=float, default=0.05, metavar="D",
                   help="joystick dead zone: |axis| below D reads as 0 [-]")
    p.add_argument("--gain", type=float, default=1.0, metavar="G", help="joystick steering gain [-]")
    p.add_argument("--invert", action="store_true", help="invert the joystick's steering axis")
    p.set_defaults(func=_play)
    return p
