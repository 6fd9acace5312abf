"""A Linux steering wheel read through evdev as the driver's "angle" action, with a calibration step.

The wheel's absolute axis (ABS_X on most wheels) gives the rim angle after calibration (:class:`WheelCalibration`:
the raw values at the centre and at both locks, and the lock-to-lock angle printed in the wheel's manual):

    θ = (raw − centre) / (raw_right − centre) · lock/2   (raw > centre, to the right; likewise to the left)

The env's "angle" action is the intended wheel angle a = θ*/angle_max (+ left, ``DriverInputParams.angle_max``,
1.5 rad), so a = clip(−θ/angle_max, −1, 1) (the raw axis grows to the right; ``invert`` for wheels that grow to
the left). A rim turned past ±angle_max saturates the action. Buttons (evdev key codes, edge-triggered): pause,
quit, and the force-feedback kill switch.

python-evdev is needed only to open a real device (:func:`sharedenv.drivers.forcefeedback.open_device`); the
driver itself reads any object with ``absinfo(code)`` and ``active_keys()``, so tests pass a fake.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from sharedenv.config import DriverInputParams, from_mapping
from sharedenv.drivers.base import BaseDriver
from sharedenv.files import write_atomic
from sharedenv.validation import ConfigError, check_fields, positive

__all__ = ["WheelDevice", "WheelCalibration", "WheelDriver", "calibrate", "ABS_X", "BTN_DEFAULTS"]

ABS_X = 0
"""evdev code of the absolute x axis (the rim of most wheels)."""
BTN_DEFAULTS = {"pause": 0x127, "quit": 0x126, "kill": 0x120}
"""Default buttons (evdev codes): pause BTN_BASE2, quit BTN_BASE and the kill switch BTN_TRIGGER (the first
button of a wheel); which physical button each is differs between wheels: check them with ``evtest``
(docs/experiments.md)."""


class WheelDevice(Protocol):
    """What :class:`WheelDriver` needs of an evdev ``InputDevice``."""

    def absinfo(self, axis_num: int) -> Any: ...

    def active_keys(self, verbose: bool = False) -> list[Any]: ...


@dataclasses.dataclass(frozen=True)
class WheelCalibration:
    """Raw axis values at the centre and at the two locks, and the lock-to-lock angle."""

    center: int = 32767
    left: int = 0
    """Raw value at full left lock."""
    right: int = 65535
    """Raw value at full right lock."""
    lock_deg: float = positive(900.0)
    """Lock-to-lock rim angle [deg] (900 for a G29; check the wheel's manual or its driver setting)."""
    axis: int = ABS_X
    invert: bool = False
    """True for wheels whose raw axis grows to the left."""

    def __post_init__(self) -> None:
        check_fields(self)
        if not self.left < self.center < self.right:
            raise ConfigError(f"WheelCalibration: left {self.left} < center {self.center} < right {self.right} "
                              "expected (turn to the locks during the calibration; a wheel growing to the left: "
                              "swap left and right and set invert)")

    def angle(self, raw: float) -> float:
        """Rim angle [rad], + to the right of the centre (before ``invert``)."""
        half = math.radians(0.5 * self.lock_deg)
        if raw >= self.center:
            theta = (raw - self.center) / (self.right - self.center) * half
        else:
            theta = (raw - self.center) / (self.center - self.left) * half
        return -theta if self.invert else theta

    def save(self, path: str | Path) -> Path:
        return write_atomic(path, json.dumps(dataclasses.asdict(self), indent=2, sort_keys=True) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> WheelCalibration:
        try:
            data = json.loads(Path(path).read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise ConfigError(f"{path}: not a readable wheel calibration ({exc})") from None
        if not isinstance(data, dict):
            raise ConfigError(f"{path}: expected a JSON object of WheelCalibration fields")
        return from_mapping(cls, data, where=str(path))


def calibrate(device: WheelDevice, wait: Callable[[str], Any], lock_deg: float = 900.0, axis: int = ABS_X
              ) -> WheelCalibration:
    """The calibration step: ``wait(prompt)`` returns once the participant / experimenter holds the wheel as
    asked (centre, full left, full right); the raw axis is read after each."""
    readings = []
    for prompt in ("Hold the wheel straight (centre) and confirm", "Turn the wheel to the full LEFT lock and confirm",
                   "Turn the wheel to the full RIGHT lock and confirm"):
        wait(prompt)
        readings.append(int(device.absinfo(axis).value))
    center, left, right = readings
    invert = left > right
    if invert:
        left, right = right, left
    return WheelCalibration(center=center, left=left, right=right, lock_deg=lock_deg, axis=axis, invert=invert)


class WheelDriver(BaseDriver):
    """A wheel as the driver's intended angle ("angle" / "angle+pedal" action modes; the pedal stays 0).

    Args:
        device: the evdev device (or a fake).
        calibration: the axis calibration.
        buttons: evdev codes of the pause / quit / kill buttons (:data:`BTN_DEFAULTS`).
        on_kill: called once when the kill button is pressed (e.g. ``ForceFeedback.kill``).
        key_source: optional callable returning pressed keyboard key names ({"pause", "quit", "kill"}) so the
            keyboard works alongside the wheel.
    """

    def __init__(self, device: WheelDevice, calibration: WheelCalibration | None = None,
                 action_mode: str = "angle", buttons: dict[str, int] | None = None,
                 on_kill: Callable[[], None] | None = None, params: DriverInputParams | None = None,
                 key_source: Callable[[], set[str]] | None = None) -> None:
        super().__init__(action_mode)
        if not action_mode.startswith("angle"):
            raise ConfigError(f"WheelDriver action_mode = {action_mode!r}; allowed 'angle' or 'angle+pedal' (the "
                              "wheel gives an angle)")
        self.device = device
        self.calibration = calibration or WheelCalibration()
        self.buttons = dict(BTN_DEFAULTS, **(buttons or {}))
        self.on_kill = on_kill
        self.angle_max = (params or DriverInputParams()).angle_max
        self._keys = key_source
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        self._seed = seed
        self.paused = False
        self.quit_requested = False
        self.killed = False
        self._down: set[str] = set()

    def command(self) -> float:
        """The normalised intended angle of the current rim position."""
        theta = self.calibration.angle(float(self.device.absinfo(self.calibration.axis).value))
        return float(np.clip(-theta / self.angle_max, -1.0, 1.0))

    def poll(self) -> None:
        """Read the buttons (edge-triggered): pause toggles, quit ends, kill calls ``on_kill`` once."""
        codes = {int(getattr(k, "code", k)) for k in self.device.active_keys()}
        pressed = {name for name, code in self.buttons.items() if code in codes}
        if self._keys is not None:
            pressed |= self._keys()
        for name in pressed - self._down:
            if name == "pause":
                self.paused = not self.paused
            elif name == "quit":
                self.quit_requested = True
            elif name == "kill" and not self.killed:
                self.killed = True
                if self.on_kill is not None:
                    self.on_kill()
        self._down = pressed

    def act(self, obs: np.ndarray, deterministic: bool) -> float | tuple[float, float]:
        self.poll()
        a = self.command()
        return (a, 0.0) if self.action_dim == 2 else a
