"""``sharedenv play``: drive a scenario yourself in real time.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from sharedenv.cli.main import float_in, int_at_least
from sharedenv.config import ACTION_MODES, USE_CASES
from sharedenv.drivers.base import BaseDriver
from sharedenv.drivers.human import (
    JoystickDriver,
    JoystickMapping,
    KeyboardDriver,
    RealTimePacer,
    SessionLog,
    _pygame,
    format_kpis,
    run_session,
    session_kpis,
)
from sharedenv.episode_log import EpisodeLog
from sharedenv.files import check_output_path, save_with_fallback

__all__ = ["add_parser", "add_device_arguments", "Devices"]


def _size(text: str) -> tuple[int, int]:
    w, sep, h = text.lower().partition("x")
    try:
        size = (int(w), int(h))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected WIDTHxHEIGHT, e.g. 1280x720") from None
    if not sep or min(size) < 200:
        raise argparse.ArgumentTypeError(f"{text!r}: expected WIDTHxHEIGHT of at least 200x200")
    return size


def add_device_arguments(p: argparse.ArgumentParser) -> None:
    """Input device, force feedback and view arguments (``play`` and ``experiment``)."""
    p.add_argument("--device", choices=("keyboard", "joystick", "wheel"), default="keyboard",
                   help="input device: keyboard (arrow keys), joystick (pygame: gamepad, steering wheel) or wheel "
                        "(evdev: the rim angle, needs --wheel)")
    p.add_argument("--axis", type=int_at_least(0), default=0, metavar="K", help="joystick axis that steers")
    p.add_argument("--pedal-axis", type=int_at_least(0), default=None, metavar="K",
                   help="joystick axis of the pedal in the +pedal modes (up = accelerator; default: none, the ACC "
                        "drives)")
    p.add_argument("--deadzone", type=float_in(0.0, 0.9), default=0.05, metavar="D",
                   help="joystick dead zone: |axis| below D reads as 0 [-]")
    p.add_argument("--gain", type=float_in(0.01, 100.0), default=1.0, metavar="G", help="joystick steering gain [-]")
    p.add_argument("--invert", action="store_true", help="invert the joystick's steering axis")
    p.add_argument("--wheel", default=None, metavar="PATH",
                   help="evdev device of the wheel (/dev/input/by-id/...-event-joystick): read by --device wheel, "
                        "force feedback with --ffb")
    p.add_argument("--calibration", default=None, metavar="FILE",
                   help="wheel calibration JSON (written by --calibrate; default: the device's axis range, 900°)")
    p.add_argument("--calibrate", action="store_true", help="run the wheel calibration first and save it to "
                   "--calibration")
    p.add_argument("--lock", type=float_in(90.0, 3600.0), default=900.0,
                   help="lock-to-lock rim angle for --calibrate [deg]")
    p.add_argument("--ffb", action="store_true", help="render the EPS motor torque on the --wheel (evdev)")
    p.add_argument("--ffb-full-scale", type=float_in(0.1, 50.0), default=2.3,
                   help="wheel torque at full effect level [N·m]")
    p.add_argument("--ffb-gain", type=float_in(0.0, 10.0), default=1.0, help="simulated -> wheel torque factor [-]")
    p.add_argument("--ffb-clamp", type=float_in(0.0, 50.0), default=2.0,
                   help="largest wheel torque [N·m] (safety clamp)")
    p.add_argument("--ffb-spring", type=float_in(0.0, 1.0), default=0.1,
                   help="centring spring, fraction of the maximum [-]")
    p.add_argument("--ffb-invert", action="store_true",
                   help="flip the force direction (check it: docs/experiments.md)")
    p.add_argument("--view", choices=("chase", "first-person", "top-down"), default="chase",
                   help="driver's view: chase camera, the driver's eye, or the top-down researcher view")
    p.add_argument("--fullscreen", action="store_true", help="start in full screen (F11 toggles)")
    p.add_argument("--size", type=_size, default=(1280, 720), metavar="WxH", help="window size (default 1280x720)")


class Devices:
    """The input device, the force feedback and the window of a session, built from the parsed arguments.

    Raises RuntimeError / ImportError / ConfigError with a one-line message for the CLI.
    """

    def __init__(self, args: argparse.Namespace, action_mode: str) -> None:
        from sharedenv.envs.view import Window

        self.args = args
        self.action_mode = action_mode
        self.pg = _pygame()
        self.killed = False
        self._wheel: Any = None
        self.ffb_config: Any = None
        if args.ffb:
            from sharedenv.drivers.forcefeedback import FfbConfig

            self.ffb_config = FfbConfig(full_scale=args.ffb_full_scale, gain=args.ffb_gain, clamp=args.ffb_clamp,
                                        spring=args.ffb_spring, invert=args.ffb_invert)
        if args.device == "wheel" or args.ffb:
            if not args.wheel:
                raise RuntimeError("--device wheel and --ffb need --wheel PATH (the evdev device)")
            from sharedenv.drivers.forcefeedback import evdev_module, open_device

            self._wheel = open_device(args.wheel)
            if args.ffb and evdev_module().ecodes.EV_FF not in self._wheel.capabilities():
                raise RuntimeError(f"{args.wheel}: the device has no force feedback (no EV_FF); see "
                                   "docs/experiments.md")
        self.window = Window(args.size, fullscreen=args.fullscreen)
        self.calibration = self._calibration() if self._wheel is not None else None
        self._ffb: Any = None

    def _calibration(self) -> Any:
        from sharedenv.drivers.wheel import WheelCalibration, calibrate

        args = self.args
        if args.calibrate:
            from sharedenv.envs.screens import Screens

            screens = Screens(self.window.canvas, self.window.present)
            cal = calibrate(self._wheel, lambda prompt: screens.message("Wheel calibration", prompt), args.lock)
            if args.calibration:
                cal.save(args.calibration)
            return cal
        if args.calibration:
            return WheelCalibration.load(args.calibration)
        info = self._wheel.absinfo(0)
        return WheelCalibration(center=(info.min + info.max) // 2, left=info.min, right=info.max)

    def _keys(self) -> set[str]:
        pg = self.pg
        pg.event.pump()
        if not pg.key.get_focused():
            return set()
        pressed = pg.key.get_pressed()
        return {n for n, k in (("pause", pg.K_p), ("quit", pg.K_ESCAPE), ("kill", pg.K_k)) if pressed[k]}

    def driver(self) -> BaseDriver:
        """A fresh driver of the chosen device."""
        args = self.args
        if args.device == "keyboard":
            return KeyboardDriver(action_mode=self.action_mode, use_key_state=True)
        if args.device == "joystick":
            mapping = JoystickMapping(axis=args.axis, deadzone=args.deadzone, gain=args.gain, invert=args.invert)
            pedal = None
            if args.pedal_axis is not None:     # pygame's y axis is −1 up; the mapping's default sign gives + up
                pedal = JoystickMapping(axis=args.pedal_axis, deadzone=args.deadzone)
            return JoystickDriver(mapping=mapping, action_mode=self.action_mode, pedal_mapping=pedal)
        from sharedenv.drivers.wheel import WheelDriver

        return WheelDriver(self._wheel, self.calibration, action_mode=self.action_mode, on_kill=self.kill,
                           key_source=self._keys)

    def feedback(self) -> Any:
        """The force feedback of one drive (None without --ffb or after the kill switch); K kills it."""
        if not self.args.ffb or self.killed:
            return None
        from sharedenv.drivers.forcefeedback import ForceFeedback

        self._ffb = ForceFeedback(self._wheel, self.ffb_config)
        return _KillKey(self._ffb, self)

    def kill(self) -> None:
        """The kill switch: no force feedback for the rest of the session."""
        self.killed = True
        if self._ffb is not None:
            self._ffb.kill()

    def view(self) -> Any:
        from sharedenv.envs.view import DriverView

        return DriverView(None, self.args.view, window=self.window)

    def close(self) -> None:
        if self._ffb is not None:
            self._ffb.stop()
        self.window.close()


class _KillKey:
    """Force feedback with the K key (and the wheel's kill button) as the kill switch."""

    def __init__(self, ffb: Any, devices: Devices) -> None:
        self.ffb, self.devices = ffb, devices

    def update(self, torque: float) -> int:
        pg = self.devices.pg
        if pg.key.get_focused() and pg.key.get_pressed()[pg.K_k]:
            self.devices.kill()
        return int(self.ffb.update(torque))

    def stop(self) -> None:
        self.ffb.stop()


def _play(args: argparse.Namespace) -> int:
    import gymnasium as gym

    import sharedenv  # noqa: F401  (registers the envs)
    from sharedenv.config import ENV_IDS
    from sharedenv.envs.screens import Screens
    from sharedenv.validation import ConfigError as _ConfigError

    env_id = ENV_IDS[args.use_case]
    if args.out:                # checked before driving: a bad path must not cost the session
        check_output_path(args.out, "--out")
        check_output_path(SessionLog.episode_path(args.out), "--out (episode log)")
    try:
        devices = Devices(args, args.action_mode)
        driver = devices.driver()
        kwargs: dict[str, Any] = {"action_mode": args.action_mode}
        if args.arbitration:
            kwargs["arbitration"] = args.arbitration
        if args.scenario:
            kwargs["scenario"] = args.scenario
        env = gym.make(env_id, **kwargs)
    except (RuntimeError, ValueError, ImportError, _ConfigError) as exc:
        print(f"sharedenv play: error: {exc}", file=sys.stderr)
        return 2
    print(f"{env_id}: {args.device}, {args.view} view; arrows / wheel steer, P pauses, F11 full screen, "
          "K force feedback off, ESC quits")
    log = SessionLog({"env_id": env_id, "device": args.device, "action_mode": args.action_mode,
                      "arbitration": args.arbitration, "scenario": args.scenario, "view": args.view})
    view = devices.view()
    try:
        run_session(env, driver, RealTimePacer(0.05), max_steps=args.max_steps, seed=args.seed, log=log,
                    view=view, feedback=devices.feedback())
        from sharedenv.envs.view import crash_explanation

        explanation = crash_explanation(getattr(env.unwrapped, "world", None))
        lines = ([explanation, ""] if explanation else []) + format_kpis(session_kpis(log), len(log))
        end_screen = args.end_screen
        if end_screen is None:   # nobody sees an offscreen / dummy display: do not wait there
            end_screen = 0.0 if devices.pg.display.get_driver() in ("offscreen", "dummy") else 30.0
        if end_screen > 0:
            Screens(devices.window.canvas, devices.window.present).message("End of the drive", "\n".join(lines),
                                                                           timeout=end_screen)
    except KeyboardInterrupt:  # keep what was driven
        episode = getattr(env.unwrapped, "episode_log", None)
        log.episode = episode if isinstance(episode, EpisodeLog) else None
        print("interrupted")
    finally:
        env.close()
        devices.close()
    if args.out:
        print(f"session log: {save_with_fallback(log.save, args.out)}")
    print(f"session ({len(log)} steps):")
    for line in format_kpis(session_kpis(log), len(log)):
        print(f"  {line}")
    timing = log.meta.get("frame_timing")
    if timing:
        print(f"  frame timing: {timing['late_frames']} late frames of {timing['frames']}, jitter "
              f"{timing['jitter_ms']:.1f} ms, max period {timing['max_period_ms']:.1f} ms")
    return 0


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``sharedenv play corrective|evasive``."""
    p = subparsers.add_parser("play", help="drive a scenario yourself in real time (keyboard, gamepad, wheel)",
                              description="Drive a scenario in real time with the automation in the loop.")
    p.add_argument("use_case", choices=USE_CASES, help="the env: corrective (overtaking in fog) or evasive "
                   "(a motorcycle invades the lane)")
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
    p.add_argument("--end-screen", type=float_in(0.0, 3600.0), default=None, metavar="S",
                   help="show the end-of-episode KPI screen for at most S seconds (ENTER closes it; 0: none; "
                        "default 30, 0 on an offscreen / dummy SDL display)")
    add_device_arguments(p)
    p.set_defaults(func=_play)
    return p
