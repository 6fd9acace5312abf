"""Force feedback and the evdev wheel with a fake evdev device: effect uploads, clamps, mapping, stop on exit."""

import math

import numpy as np
import pytest

from sharedenv.drivers.forcefeedback import DIRECTION_LEFT, LEVEL_MAX, FfbConfig, ForceFeedback
from sharedenv.drivers.human import RealTimePacer, run_session
from sharedenv.drivers.wheel import BTN_DEFAULTS, WheelCalibration, WheelDriver, calibrate
from sharedenv.observation import OBS_SIZE
from sharedenv.validation import ConfigError

evdev = pytest.importorskip("evdev")
from evdev import ecodes  # noqa: E402

OBS = np.zeros(OBS_SIZE)


class FakeDevice:
    """Records what a wheel driver would receive (uploads keep the fields, not the ctypes object)."""

    def __init__(self, raw: int = 32767) -> None:
        self.effects: dict[int, dict] = {}
        self.uploads: list[dict] = []
        self.writes: list[tuple[int, int, int]] = []
        self.erased: list[int] = []
        self.playing: set[int] = set()
        self.raw = raw
        self.keys: list[int] = []
        self._next = 0

    def upload_effect(self, effect) -> int:
        eid = effect.id if effect.id >= 0 else self._next
        if effect.id < 0:
            self._next += 1
        rec = {"id": eid, "type": effect.type, "direction": effect.direction}
        if effect.type == ecodes.FF_CONSTANT:
            rec["level"] = effect.u.ff_constant_effect.level
        else:
            rec["coeff"] = effect.u.ff_condition_effect[0].right_coeff
        self.effects[eid] = rec
        self.uploads.append(rec)
        return eid

    def erase_effect(self, ff_id: int) -> None:
        self.erased.append(ff_id)
        self.effects.pop(ff_id)

    def write(self, etype: int, code: int, value: int) -> None:
        self.writes.append((etype, code, value))
        if etype == ecodes.EV_FF and code in self.effects:
            (self.playing.add if value else self.playing.discard)(code)

    def absinfo(self, axis: int):
        return evdev.AbsInfo(self.raw, 0, 65535, 0, 0, 0)

    def active_keys(self, verbose: bool = False) -> list[int]:
        return list(self.keys)

    def constant(self) -> dict:
        return next(e for e in self.effects.values() if e["type"] == ecodes.FF_CONSTANT)


def test_levels_are_scaled_clamped_and_signed() -> None:
    cfg = FfbConfig(full_scale=2.0, gain=0.5, clamp=1.5)
    assert cfg.level(2.0) == round(LEVEL_MAX * 1.0 / 2.0)           # 0.5 · 2 N·m = 1 N·m of 2 N·m
    assert cfg.level(100.0) == round(LEVEL_MAX * 1.5 / 2.0)         # clamped at 1.5 N·m
    assert cfg.level(-100.0) == -round(LEVEL_MAX * 1.5 / 2.0)
    assert cfg.level(float("nan")) == 0
    assert FfbConfig(full_scale=1.0, clamp=5.0).level(3.0) == LEVEL_MAX   # never beyond the 16-bit range
    assert FfbConfig(invert=True).level(1.0) == -FfbConfig().level(1.0)
    with pytest.raises(ConfigError, match="clamp"):
        FfbConfig(clamp=-1.0)


def test_effects_are_uploaded_updated_in_place_and_stopped() -> None:
    dev = FakeDevice()
    cfg = FfbConfig(full_scale=2.0, gain=1.0, clamp=1.0, spring=0.2, device_gain=0.5)
    fb = ForceFeedback(dev, cfg)
    assert (ecodes.EV_FF, ecodes.FF_GAIN, round(0.5 * 0xFFFF)) in dev.writes
    const = dev.constant()
    assert const["direction"] == DIRECTION_LEFT and const["level"] == 0
    spring = next(e for e in dev.effects.values() if e["type"] == ecodes.FF_SPRING)
    assert spring["coeff"] == round(0.2 * 0x7FFF)
    assert dev.playing == {const["id"], spring["id"]}
    assert fb.update(0.5) == round(LEVEL_MAX * 0.25) and dev.constant()["level"] == round(LEVEL_MAX * 0.25)
    assert fb.update(3.0) == round(LEVEL_MAX * 0.5)                  # clamped at 1 N·m of 2 N·m
    n = len(dev.uploads)
    fb.update(3.0)                                                    # same level: no USB traffic
    assert len(dev.uploads) == n
    assert {u["id"] for u in dev.uploads if u["type"] == ecodes.FF_CONSTANT} == {const["id"]}  # updated in place
    fb.stop()
    assert dev.playing == set() and sorted(dev.erased) == sorted([const["id"], spring["id"]])
    assert fb.update(2.0) == 0 and len(dev.uploads) == n
    fb.stop()                                                         # idempotent


def test_kill_switch_ends_the_force_for_the_session() -> None:
    dev = FakeDevice()
    fb = ForceFeedback(dev, FfbConfig(spring=0.0))
    fb.update(1.0)
    driver = WheelDriver(dev, WheelCalibration(), on_kill=fb.kill)
    dev.keys = [BTN_DEFAULTS["kill"]]
    driver.predict(OBS)
    assert fb.killed and dev.playing == set() and fb.update(1.5) == 0


def test_wheel_angle_maps_to_the_angle_action_after_calibration() -> None:
    dev = FakeDevice()
    readings = iter([30000, 1000, 61000])          # centre, full left, full right

    def wait(prompt: str) -> None:
        dev.raw = next(readings)

    cal = calibrate(dev, wait, lock_deg=900.0)
    assert (cal.center, cal.left, cal.right, cal.invert) == (30000, 1000, 61000, False)
    driver = WheelDriver(dev, cal)
    dev.raw = 30000
    assert driver.predict(OBS)[0][0] == pytest.approx(0.0)
    # 45° to the right of the centre: θ = (raw − c)/(right − c) · 450° -> raw = c + 0.1 (right − c)
    dev.raw = 30000 + 3100
    expected = -math.radians(45.0) / 1.5                     # + is left, angle_max 1.5 rad
    assert driver.predict(OBS)[0][0] == pytest.approx(expected, rel=1e-6)
    dev.raw = 30000 - 2900                                   # 45° to the left
    assert driver.predict(OBS)[0][0] == pytest.approx(-expected, rel=1e-6)
    dev.raw = 1000                                           # far past angle_max: saturated
    assert driver.predict(OBS)[0][0] == pytest.approx(1.0)
    dev.keys = [BTN_DEFAULTS["pause"]]
    driver.predict(OBS)
    driver.predict(OBS)                              # held: toggles once
    assert driver.paused
    with pytest.raises(ConfigError, match="left"):
        WheelCalibration(center=10, left=20, right=30)
    with pytest.raises(ConfigError, match="angle"):
        WheelDriver(dev, cal, action_mode="torque")


def test_calibration_round_trips_and_detects_an_inverted_axis(tmp_path) -> None:
    dev = FakeDevice()
    readings = iter([500, 900, 100])               # the raw axis grows to the left

    def wait(prompt: str) -> None:
        dev.raw = next(readings)

    cal = calibrate(dev, wait, lock_deg=540.0)
    assert cal.invert and (cal.left, cal.right) == (100, 900)
    assert WheelCalibration.load(cal.save(tmp_path / "wheel.json")) == cal
    (tmp_path / "bad.json").write_text('{"lock_deg": -1}')
    with pytest.raises(ConfigError, match="bad.json"):
        WheelCalibration.load(tmp_path / "bad.json")


class _TorqueEnv:
    """A stand-in env whose motor torque ramps past the clamp; crashes (raises) at step ``fail_at``."""

    render_mode = None

    def __init__(self, fail_at: int | None = None) -> None:
        self.unwrapped = self
        self.fail_at = fail_at
        self.k = 0

    def reset(self, seed=None):
        self.k = 0
        return OBS.astype(np.float32), {}

    def step(self, action):
        self.k += 1
        if self.fail_at is not None and self.k >= self.fail_at:
            raise RuntimeError("simulated crash of the program")
        return OBS.astype(np.float32), 0.0, self.k >= 5, False, {"torque_motor": 2.0 * self.k}


def test_session_sends_the_clamped_torque_and_stops_on_exit_and_on_a_crash() -> None:
    dev = FakeDevice(raw=32767)
    cfg = FfbConfig(full_scale=4.0, clamp=5.0, spring=0.0)
    fb = ForceFeedback(dev, cfg)
    driver = WheelDriver(dev, WheelCalibration())
    clock = iter(np.arange(0.0, 100.0, 0.05))
    pacer = RealTimePacer(0.05, clock=lambda: float(next(clock)), sleep=lambda s: None)
    log = run_session(_TorqueEnv(), driver, pacer, feedback=fb)
    levels = [u["level"] for u in dev.uploads if u["type"] == ecodes.FF_CONSTANT]
    # torques 2, 4, 6, 8, 10 N·m -> clamped at 5 N·m, full scale 4 N·m -> the 16-bit maximum
    assert levels == [0, round(LEVEL_MAX * 0.5), LEVEL_MAX]
    assert fb.stopped and dev.playing == set() and log.meta["completed"] is True
    dev2 = FakeDevice()
    fb2 = ForceFeedback(dev2, cfg)
    with pytest.raises(RuntimeError, match="simulated crash"):
        run_session(_TorqueEnv(fail_at=3), WheelDriver(dev2, WheelCalibration()), feedback=fb2)
    assert fb2.stopped and dev2.playing == set()


def test_effects_are_stopped_at_interpreter_exit(tmp_path) -> None:
    import os
    import subprocess
    import sys
    from pathlib import Path

    code = (
        "from sharedenv.drivers.forcefeedback import ForceFeedback, FfbConfig\n"
        "class Dev:\n"
        "    def upload_effect(self, e): return 0\n"
        "    def write(self, t, c, v): pass\n"
        "    def erase_effect(self, i): print('erased', i, flush=True)\n"
        "fb = ForceFeedback(Dev(), FfbConfig(spring=0.0))\n"
        "fb.update(1.0)\n"
        "raise SystemExit(3)   # the program ends without calling stop()\n"
    )
    root = str(Path(__file__).resolve().parents[2])
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PYTHONPATH": root})
    assert out.returncode == 3 and out.stdout.strip() == "erased 0", out.stderr
