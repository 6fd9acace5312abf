"""Force feedback on Linux steering wheels through evdev (python-evdev): the automation's torque felt by a person.

The EPS motor torque T_motor [N·m] of the env (``info["torque_motor"]``, + left, eq. (1)'s assist torque as the
execution level applies it) is rendered as a constant-force effect (FF_CONSTANT) updated at the control rate
(every env step, 20 Hz; the effect is re-uploaded with its id only when its level changes), plus a centring
spring (FF_SPRING) for the wheel's own self-aligning feel, a global gain (FF_GAIN) and a safety clamp:

    T_wheel = clip(gain · T_motor, −clamp, +clamp),   level = round(32767 · T_wheel / full_scale)

with ``full_scale`` the wheel's torque at level 32767 (its peak torque, e.g. ≈ 2.3 N·m for a Logitech G29, ≈ 8
N·m for a Fanatec CSL DD 8 Nm; see docs/experiments.md). The effect's direction is 0x4000 (the Linux
force-feedback convention: 0x4000 = towards the left, ``include/uapi/linux/input.h``), so a positive level
pulls the rim to the left, the env's + direction; ``invert`` flips it for wheels that report the other way.

Safety: ``kill()`` (the kill switch: a wheel button, the K key) sets the force to zero, erases the effects and
ignores every later update of the session; ``stop()`` does the same at the end of a drive, on ESC, on an
exception (``run_session``'s ``finally``) and at interpreter exit (``atexit``), so a crash of the program
never leaves a wheel pulling.

python-evdev is imported lazily (:func:`evdev_module`): without it, opening a wheel raises an ImportError that
says how to install it (``pip install 'sharedenv[human]'``). Tests pass a fake device (any object with
``upload_effect``, ``erase_effect``, ``write``).
"""

from __future__ import annotations

import atexit
import dataclasses
import math
from typing import Any, Protocol

from sharedenv.validation import check_fields, positive, ranged

__all__ = ["FfbDevice", "FfbConfig", "ForceFeedback", "evdev_module", "open_device", "LEVEL_MAX",
           "DIRECTION_LEFT"]

LEVEL_MAX = 32767
"""Largest magnitude of an FF_CONSTANT level (signed 16 bit) [-]."""
DIRECTION_LEFT = 0x4000
"""Effect direction "left" of the Linux force-feedback API [-]."""


def evdev_module() -> Any:
    """python-evdev, imported on first use; a clear ImportError without it."""
    try:
        import evdev
        import evdev.ff  # noqa: F401
    except ImportError as exc:
        raise ImportError("force feedback and evdev wheels need python-evdev (Linux): "
                          "pip install 'sharedenv[human]' (or pip install evdev)") from exc
    return evdev


def open_device(path: str) -> Any:
    """The evdev input device at ``path`` (e.g. /dev/input/event5 or /dev/input/by-id/...-event-joystick)."""
    evdev = evdev_module()
    try:
        return evdev.InputDevice(path)
    except OSError as exc:
        raise RuntimeError(f"cannot open the wheel {path!r}: {exc.strerror} (is the path right, and may this "
                           "user read /dev/input? see docs/experiments.md)") from None


class FfbDevice(Protocol):
    """What :class:`ForceFeedback` needs of an evdev ``InputDevice``."""

    def upload_effect(self, effect: Any) -> int: ...

    def erase_effect(self, ff_id: int) -> None: ...

    def write(self, etype: int, code: int, value: int) -> None: ...


@dataclasses.dataclass(frozen=True)
class FfbConfig:
    """How the simulated torque is rendered on the wheel."""

    full_scale: float = positive(2.3)
    """Wheel torque at the largest effect level [N·m] (the wheel's peak torque; 2.3: Logitech G29)."""
    gain: float = ranged(1.0, 0.0, 10.0)
    """Simulated torque -> wheel torque factor [-] (< 1 when the rig's wheel is weaker than the EPS)."""
    clamp: float = positive(2.0)
    """Largest wheel torque ever commanded [N·m] (safety clamp, applied after the gain)."""
    spring: float = ranged(0.1, 0.0, 1.0)
    """Centring-spring coefficient as a fraction of the device's maximum [-] (0: no spring)."""
    device_gain: float = ranged(1.0, 0.0, 1.0)
    """The device's global force gain FF_GAIN [-]."""
    invert: bool = False
    """Flip the force direction (wheels whose driver maps 0x4000 to the right)."""

    def __post_init__(self) -> None:
        check_fields(self)

    def level(self, torque: float) -> int:
        """The FF_CONSTANT level of a simulated torque [N·m] (module docstring), clamped."""
        if not math.isfinite(torque):
            return 0
        wheel = max(-self.clamp, min(self.clamp, self.gain * torque))
        level = round(LEVEL_MAX * wheel / self.full_scale)
        level = max(-LEVEL_MAX, min(LEVEL_MAX, level))
        return -level if self.invert else level


class ForceFeedback:
    """The constant-force and spring effects of one wheel; ``update(torque)`` every step, ``stop()`` at the end.

    Args:
        device: the evdev device (or a fake with the same methods).
        config: the rendering parameters.
        ff: the ``evdev.ff`` module (default: python-evdev's, imported lazily).
        ecodes: the ``evdev.ecodes`` module (default: python-evdev's).
    """

    def __init__(self, device: FfbDevice, config: FfbConfig | None = None, ff: Any = None,
                 ecodes: Any = None) -> None:
        if ff is None or ecodes is None:
            evdev = evdev_module()
            ff, ecodes = evdev.ff, evdev.ecodes
        self.device = device
        self.config = config or FfbConfig()
        self.ff, self.ecodes = ff, ecodes
        self.killed = False
        self.stopped = False
        self.level = 0
        self.updates = 0
        self._constant_id: int | None = None
        self._spring_id: int | None = None
        ec = ecodes
        device.write(ec.EV_FF, ec.FF_GAIN, int(round(0xFFFF * self.config.device_gain)))
        device.write(ec.EV_FF, ec.FF_AUTOCENTER, 0)  # the spring below replaces the device's own centring
        self._constant_id = device.upload_effect(self._constant(0))
        device.write(ec.EV_FF, self._constant_id, 1)
        if self.config.spring > 0.0:
            self._spring_id = device.upload_effect(self._spring(self.config.spring))
            device.write(ec.EV_FF, self._spring_id, 1)
        atexit.register(self.stop)

    def _constant(self, level: int, effect_id: int = -1) -> Any:
        ff = self.ff
        return ff.Effect(self.ecodes.FF_CONSTANT, effect_id, DIRECTION_LEFT, ff.Trigger(0, 0), ff.Replay(0xFFFF, 0),
                         ff.EffectType(ff_constant_effect=ff.Constant(level, ff.Envelope(0, 0, 0, 0))))

    def _spring(self, fraction: float) -> Any:
        ff = self.ff
        coeff = int(round(fraction * 0x7FFF))
        cond = (ff.Condition * 2)(ff.Condition(0xFFFF, 0xFFFF, coeff, coeff, 0, 0),
                                  ff.Condition(0xFFFF, 0xFFFF, coeff, coeff, 0, 0))
        return ff.Effect(self.ecodes.FF_SPRING, -1, 0, ff.Trigger(0, 0), ff.Replay(0xFFFF, 0),
                         ff.EffectType(ff_condition_effect=cond))

    def update(self, torque: float) -> int:
        """Render the simulated torque [N·m] now; returns the level sent (0 once killed or stopped)."""
        if self.killed or self.stopped:
            return 0
        level = self.config.level(torque)
        if level != self.level and self._constant_id is not None:
            self.device.upload_effect(self._constant(level, self._constant_id))
            self.level = level
            self.updates += 1
        return self.level

    def kill(self) -> None:
        """The kill switch: no force from now on (the effects are stopped and erased)."""
        self.killed = True
        self.stop()

    def stop(self) -> None:
        """Stop and erase the effects (idempotent; also registered with atexit)."""
        if self.stopped:
            return
        self.stopped = True
        ec = self.ecodes
        for effect_id in (self._constant_id, self._spring_id):
            if effect_id is None:
                continue
            try:
                self.device.write(ec.EV_FF, effect_id, 0)
                self.device.erase_effect(effect_id)
            except OSError:  # the wheel was unplugged: nothing left to stop
                pass
        self._constant_id = self._spring_id = None
        self.level = 0
        atexit.unregister(self.stop)
