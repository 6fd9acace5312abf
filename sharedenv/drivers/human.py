"""Human drivers: keyboard and gamepad / steering wheel (pygame), real-time pacing, session logs (the command
is ``sharedenv play``).

- Keyboard (:class:`KeyboardDriver`): arrow keys (or A / D) are bang-bang; :class:`KeyboardMapping` integrates
  them into a smooth command: while a key is held the command moves at ``rate`` toward ±1, released it returns
  to 0 at ``centering_rate`` (self-centring), both rate limits in full-scale units per second. In the "+pedal"
  action modes UP / W (accelerator) and DOWN / S (brake) drive the pedal the same way (``pedal_mapping``;
  released: 0, the ACC drives). P or SPACE toggles pause, ESC (or closing the window) ends the session.
- Gamepad / wheel (:class:`JoystickDriver`): one axis through :class:`JoystickMapping` (deadzone, gain,
  invert); pygame's axis is −1 left / +1 right, the env's action is + left, so the default maps a = −axis. In
  the "+pedal" modes a second axis (``pedal_mapping``, e.g. the left stick's y, −1 up) gives the pedal
  p = −axis (up: accelerator, down: brake); without one the pedal stays 0 (the ACC drives).
  Force feedback is outside pygame: the automation torque is shown on screen by the env's renderer.
- :class:`RealTimePacer`: holds a 20 Hz loop to wall time with an injectable clock and sleep (tests use a
  fake).
- :class:`SessionLog`: every step's action (steering and pedal), observation and an info subset, saved as
  ``.npz`` next to the env's :class:`sharedenv.episode_log.EpisodeLog` (``<name>.episode.npz``), loadable by a
  study.

Both drivers follow the driver protocol (``predict`` / ``reset``); the action is the normalised torque or
intended wheel angle of the env's action mode.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from sharedenv.drivers.base import BaseDriver
from sharedenv.episode_log import MODE_CODES, EpisodeLog, LogFormatError
from sharedenv.files import load_npz, write_atomic
from sharedenv.observation import OBS_NAMES, OBS_SIZE
from sharedenv.validation import ConfigError, check_fields, positive, ranged

__all__ = [
    "KeyboardMapping", "KeyboardDriver", "JoystickMapping", "JoystickDriver", "RealTimePacer", "SessionLog",
    "INFO_KEYS", "LATE_FRACTION", "frame_timing", "run_session", "session_kpis", "format_kpis",
]

INFO_KEYS = ("authority", "torque_mpc", "torque_motor", "torque_driver", "steering_angle", "e_y", "ttc",
             "dtc", "mode", "nmpc_status", "crashed", "road_departure", "off_road")
"""The env info entries a session log keeps every step (``mode`` stored as its MODE_CODES code)."""


def _pygame() -> Any:
    try:
        import pygame
    except ImportError as exc:  # pragma: no cover - highway-env depends on pygame-ce
        raise ImportError("pygame is needed for human drivers: pip install pygame-ce") from exc
    return pygame


# ---------------------------------------------------------------------------------------------- keyboard
@dataclasses.dataclass(frozen=True)
class KeyboardMapping:
    """Bang-bang keys -> smooth, rate-limited, self-centring command in [-1, 1]."""

    rate: float = positive(1.5)
    """Rate at which a held key moves the command toward ±1 [full scale/s] (1.5: full lock in 0.67 s)."""
    centering_rate: float = positive(2.5)
    """Rate at which the released command returns to 0 [full scale/s]."""
    limit: float = ranged(1.0, 0.0, 1.0, low_open=True)
    """Largest |command| the keys reach [-] (≤ 1)."""

    def __post_init__(self) -> None:
        check_fields(self)

    def update(self, command: float, left: bool, right: bool, dt: float) -> float:
        """The next command after ``dt`` seconds with the keys held (left = +, both or none = centring)."""
        if left != right:
            target = self.limit if left else -self.limit
            step = self.rate * dt
        else:
            target, step = 0.0, self.centering_rate * dt
        return command + float(np.clip(target - command, -step, step))


class KeyboardDriver(BaseDriver):
    """Keyboard driver: reads pygame key events (and, with window focus, the key state), maps them smoothly.

    Args:
        mapping: key -> command mapping (steering: LEFT / A +, RIGHT / D −).
        action_mode: the env's action mode (the command is the normalised torque or intended angle; the
            "+pedal" modes add the pedal).
        pedal_mapping: key -> pedal mapping of the "+pedal" modes (UP / W +, DOWN / S −; default: the
            steering mapping's rates).
        dt: control period [s].
        event_source: returns the pending pygame events (default ``pygame.event.get``).
        use_key_state: with keyboard focus, read held keys from ``pygame.key.get_pressed()`` instead of the
            events (robust when a renderer consumes events); tests drive it with posted events only.
    """

    def __init__(self, mapping: KeyboardMapping | None = None, action_mode: str = "angle", dt: float = 0.05,
                 event_source: Callable[[], Iterable[Any]] | None = None,
                 use_key_state: bool = False, pedal_mapping: KeyboardMapping | None = None) -> None:
        super().__init__(action_mode)
        self.mapping = mapping or KeyboardMapping()
        self.pedal_mapping = pedal_mapping or self.mapping
        self.dt = dt
        self._pg = _pygame()
        self._events = event_source or self._pg.event.get
        self.use_key_state = use_key_state
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        self._seed = seed
        self.command = 0.0
        self.pedal = 0.0
        self.held: set[str] = set()
        self.paused = False
        self.quit_requested = False
        self._pause_was_down = False

    def _key_name(self, key: int) -> str | None:
        pg = self._pg
        return {pg.K_LEFT: "left", pg.K_a: "left", pg.K_RIGHT: "right", pg.K_d: "right", pg.K_UP: "up",
                pg.K_w: "up", pg.K_DOWN: "down", pg.K_s: "down", pg.K_p: "pause", pg.K_SPACE: "pause",
                pg.K_ESCAPE: "quit"}.get(key)

    def poll(self) -> None:
        """Process pending events (held keys, pause, quit)."""
        pg = self._pg
        state_mode = self.use_key_state and pg.display.get_init() and pg.key.get_focused()
        for event in self._events():
            if event.type == pg.QUIT:
                self.quit_requested = True
            elif event.type in (pg.KEYDOWN, pg.KEYUP):
                name = self._key_name(event.key)
                down = event.type == pg.KEYDOWN
                if name == "quit" and down:
                    self.quit_requested = True
                elif name == "pause" and down and not state_mode:
                    self.paused = not self.paused
                elif name in ("left", "right", "up", "down"):
                    (self.held.add if down else self.held.discard)(name)
        if state_mode:
            pressed = pg.key.get_pressed()
            self.held = {n for n, keys in (("left", (pg.K_LEFT, pg.K_a)), ("right", (pg.K_RIGHT, pg.K_d)),
                                           ("up", (pg.K_UP, pg.K_w)), ("down", (pg.K_DOWN, pg.K_s)))
                         if any(pressed[k] for k in keys)}
            pause_down = pressed[pg.K_p] or pressed[pg.K_SPACE]
            if pause_down and not self._pause_was_down:
                self.paused = not self.paused
            self._pause_was_down = bool(pause_down)
            if pressed[pg.K_ESCAPE]:
                self.quit_requested = True

    def act(self, obs: np.ndarray, deterministic: bool) -> float | tuple[float, float]:
        self.poll()
        if not self.paused:
            left, right = "left" in self.held, "right" in self.held
            self.command = self.mapping.update(self.command, left, right, self.dt)
            if self.action_dim == 2:
                self.pedal = self.pedal_mapping.update(self.pedal, "up" in self.held, "down" in self.held, self.dt)
        return (self.command, self.pedal) if self.action_dim == 2 else self.command


# ---------------------------------------------------------------------------------------------- joystick
class JoystickLike(Protocol):
    """What the joystick driver needs from a ``pygame.joystick.Joystick`` (a test passes a fake)."""

    def get_axis(self, axis: int) -> float: ...

    def get_button(self, button: int) -> bool: ...


@dataclasses.dataclass(frozen=True)
class JoystickMapping:
    """Axis -> command: a = clip(sign·gain·dz(axis), ±1), sign = −1 (pygame + is right, action + is left)."""

    axis: int = 0
    """Joystick axis index (0: left stick x on gamepads, the wheel on most wheels)."""
    deadzone: float = ranged(0.05, 0.0, 1.0, high_open=True)
    """|axis| below this reads 0; above it the remaining range is rescaled to [0, 1] [-]."""
    gain: float = positive(1.0)
    """Multiplier after the deadzone [-]."""
    invert: bool = False
    """Flip the sign (for devices whose axis is + left)."""
    pause_button: int = 7
    """Button index that toggles pause (7: Start on XInput pads); −1 disables it."""
    quit_button: int = 6
    """Button index that ends the session (6: Back on XInput pads); −1 disables it."""

    def __post_init__(self) -> None:
        check_fields(self)
        if not isinstance(self.axis, int) or self.axis < 0:
            raise ConfigError(f"JoystickMapping.axis = {self.axis!r}; allowed an integer ≥ 0")

    def map(self, value: float) -> float:
        """The normalised command for a raw axis value in [-1, 1]."""
        mag = abs(value)
        shaped = 0.0
        if mag > self.deadzone:
            shaped = float(np.copysign((mag - self.deadzone) / (1.0 - self.deadzone), value))
        sign = 1.0 if self.invert else -1.0
        return float(np.clip(sign * self.gain * shaped, -1.0, 1.0))


class JoystickDriver(BaseDriver):
    """Gamepad / steering-wheel driver (pygame joystick API or any object with get_axis / get_button)."""

    def __init__(self, joystick: JoystickLike | None = None, mapping: JoystickMapping | None = None,
                 action_mode: str = "angle", event_source: Callable[[], Iterable[Any]] | None = None,
                 pedal_mapping: JoystickMapping | None = None) -> None:
        super().__init__(action_mode)
        self.pedal_mapping = pedal_mapping
        self._pg = _pygame()
        if joystick is None:
            self._pg.joystick.init()
            if self._pg.joystick.get_count() == 0:
                raise RuntimeError("no joystick / wheel found (pygame.joystick.get_count() == 0)")
            joystick = self._pg.joystick.Joystick(0)
        self.joystick = joystick
        self.mapping = mapping or JoystickMapping()
        self._events = event_source or self._pg.event.get
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        self._seed = seed
        self.paused = False
        self.quit_requested = False
        self._buttons_down: set[int] = set()

    def poll(self) -> None:
        """Pump events (window close, ESC) and read the pause / quit buttons (edge-triggered)."""
        pg = self._pg
        for event in self._events():
            if event.type == pg.QUIT or (event.type == pg.KEYDOWN and event.key == pg.K_ESCAPE):
                self.quit_requested = True
        for button, action in ((self.mapping.pause_button, "pause"), (self.mapping.quit_button, "quit")):
            if button < 0:
                continue
            down = bool(self.joystick.get_button(button))
            if down and button not in self._buttons_down:
                if action == "pause":
                    self.paused = not self.paused
                else:
                    self.quit_requested = True
            (self._buttons_down.add if down else self._buttons_down.discard)(button)

    def act(self, obs: np.ndarray, deterministic: bool) -> float | tuple[float, float]:
        self.poll()
        steer = self.mapping.map(float(self.joystick.get_axis(self.mapping.axis)))
        if self.action_dim == 1:
            return steer
        pm = self.pedal_mapping
        pedal = pm.map(float(self.joystick.get_axis(pm.axis))) if pm is not None else 0.0
        return steer, pedal


# ---------------------------------------------------------------------------------------------- pacing
class RealTimePacer:
    """Keeps a loop at a fixed period in wall time (20 Hz by default).

    ``wait()`` sleeps until the next tick. A step that overran by more than one period drops the missed ticks
    (the schedule restarts from now, counted in ``overruns``) instead of rushing to catch up.
    """

    def __init__(self, period: float = 0.05, clock: Callable[[], float] = time.perf_counter,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        if not period > 0:
            raise ValueError(f"RealTimePacer.period = {period!r}; allowed > 0")
        self.period = period
        self._clock = clock
        self._sleep = sleep
        self.overruns = 0
        self.ticks = 0
        self.tick_times: list[float] = []
        self._next: float | None = None

    def start(self) -> None:
        """(Re)start the schedule at the current time."""
        now = self._clock()
        self._next = now + self.period
        self.ticks = 0
        self.tick_times = [now]

    def wait(self) -> float:
        """Sleep until the next tick; returns the time slept [s] (0 when late)."""
        if self._next is None:
            self.start()
        assert self._next is not None
        now = self._clock()
        slept = 0.0
        if now < self._next:
            slept = self._next - now
            self._sleep(slept)
            self._next += self.period
        elif now - self._next > self.period:
            self.overruns += 1
            self._next = now + self.period
        else:
            self._next += self.period
        self.ticks += 1
        self.tick_times.append(self._clock())
        return slept

    def statistics(self) -> dict[str, float | int]:
        """Frame timing of the ticks since :meth:`start`: see :func:`frame_timing`."""
        return frame_timing(self.tick_times, self.period)


LATE_FRACTION = 0.5
"""A frame is late when it comes more than this fraction of a period after its due time [-]."""


def frame_timing(times: Sequence[float], period: float) -> dict[str, float | int]:
    """Statistics of the tick times of a real-time loop (wall clock [s]).

    Returns frames (tick intervals), period_ms (the nominal period), mean_period_ms, jitter_ms (standard
    deviation of the tick intervals: the control-rate jitter), p95_period_ms and max_period_ms [ms],
    late_frames (intervals > (1 + LATE_FRACTION) · period) and late_fraction; the interval statistics are NaN
    with fewer than two ticks.
    """
    t = np.asarray(times, dtype=float)
    dt = np.diff(t) if t.size > 1 else np.zeros(0)
    late = int((dt > (1.0 + LATE_FRACTION) * period).sum())
    nan = float("nan")
    return {"frames": int(dt.size), "period_ms": 1e3 * period,
            "mean_period_ms": float(1e3 * dt.mean()) if dt.size else nan,
            "jitter_ms": float(1e3 * dt.std()) if dt.size else nan,
            "p95_period_ms": float(1e3 * np.percentile(dt, 95)) if dt.size else nan,
            "max_period_ms": float(1e3 * dt.max()) if dt.size else nan,
            "late_frames": late, "late_fraction": late / dt.size if dt.size else 0.0}


# ---------------------------------------------------------------------------------------------- session log
def _info_value(key: str, value: Any) -> float:
    if key == "mode":
        return float(MODE_CODES.get(str(value), -1)) if not isinstance(value, (int, float)) else float(value)
    if value is None:
        return float("nan")
    return float(value)


class SessionLog:
    """A recorded human session: per step t, action (steering), pedal (0 in the 1-D modes), observation and
    INFO_KEYS; plus meta.

    ``save(path)`` writes ``path`` (.npz: arrays + ``meta`` JSON) and, when an episode log is attached,
    ``<stem>.episode.npz`` with :meth:`EpisodeLog.save`; ``load(path)`` reads both back.
    """

    def __init__(self, meta: Mapping[str, Any] | None = None) -> None:
        self.meta: dict[str, Any] = dict(meta or {})
        self.t: list[float] = []
        self.action: list[float] = []
        self.pedal: list[float] = []
        self.obs: list[np.ndarray] = []
        self.info: dict[str, list[float]] = {k: [] for k in INFO_KEYS}
        self.episode: EpisodeLog | None = None

    def __len__(self) -> int:
        return len(self.t)

    def record(self, t: float, action: float, obs: np.ndarray, info: Mapping[str, Any], pedal: float = 0.0) -> None:
        """Append one env step (steering action and pedal, the observation after the step, the info it returned)."""
        self.t.append(float(t))
        self.action.append(float(action))
        self.pedal.append(float(pedal))
        self.obs.append(np.asarray(obs, dtype=np.float32).reshape(OBS_SIZE).copy())
        for k in INFO_KEYS:
            self.info[k].append(_info_value(k, info.get(k)))

    def arrays(self) -> dict[str, np.ndarray]:
        """The recorded steps as arrays: t, action, pedal (T,), obs (T, OBS_SIZE) and info_<key> (T,)."""
        out: dict[str, np.ndarray] = {
            "t": np.asarray(self.t, dtype=np.float64), "action": np.asarray(self.action, dtype=np.float64),
            "pedal": np.asarray(self.pedal, dtype=np.float64),
            "obs": np.asarray(self.obs, dtype=np.float32).reshape(len(self.obs), OBS_SIZE)}
        out.update({f"info_{k}": np.asarray(v, dtype=np.float64) for k, v in self.info.items()})
        return out

    @staticmethod
    def episode_path(path: str | Path) -> Path:
        path = Path(path)
        return path.with_name(path.stem + ".episode.npz")

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        meta = dict(self.meta, obs_names=list(OBS_NAMES), info_keys=list(INFO_KEYS))
        arrays = dict(self.arrays(), meta=np.array(json.dumps(meta, sort_keys=True, default=str)))
        write_atomic(path, lambda fh: np.savez_compressed(fh, **arrays))  # type: ignore[arg-type]
        if self.episode is not None:
            self.episode.save(self.episode_path(path))
        return path

    @classmethod
    def load(cls, path: str | Path) -> SessionLog:
        """Read a session saved by :meth:`save` (and its episode log if present)."""
        path = Path(path)
        arrays, meta = load_npz(path, LogFormatError, "session log")
        keys = meta.get("info_keys")
        if not isinstance(keys, list) or not all(isinstance(k, str) for k in keys):
            raise LogFormatError(f"{path}: session log meta has no 'info_keys' list of names")
        needed = ["t", "action", "obs", *(f"info_{k}" for k in keys)]
        missing = [k for k in needed if k not in arrays]
        if missing:
            raise LogFormatError(f"{path}: session log is missing array(s) {missing}")
        n = len(arrays["t"]) if arrays["t"].ndim == 1 else -1
        if "pedal" in arrays:           # logs written before the "+pedal" modes have none: pedal 0
            needed.append("pedal")
        for k in needed:
            a = arrays[k]
            shape = (n, OBS_SIZE) if k == "obs" else (n,)
            if a.shape != shape or a.dtype.kind not in "biuf":
                raise LogFormatError(f"{path}: session log array {k!r} has shape {a.shape} and dtype {a.dtype}, "
                                     f"expected a numeric array of shape {shape}")
            if k.startswith("info_"):       # info values may be inf (no TTC) or NaN (a key the env did not give)
                continue
            bad = ~np.isfinite(a)
            if bad.any():
                raise LogFormatError(f"{path}: session log array {k!r} holds {a.flat[int(np.argmax(bad))]} at "
                                     f"row {int(np.argmax(bad.reshape(n, -1).any(axis=1)))}")
        log = cls({k: v for k, v in meta.items() if k not in ("obs_names", "info_keys")})
        log.t = arrays["t"].tolist()
        log.action = arrays["action"].tolist()
        log.pedal = arrays["pedal"].tolist() if "pedal" in arrays else [0.0] * n
        log.obs = list(arrays["obs"])
        log.info = {k: arrays[f"info_{k}"].tolist() for k in keys}
        episode = cls.episode_path(path)
        if episode.is_file():
            log.episode = EpisodeLog.load(episode)
        return log


# ---------------------------------------------------------------------------------------------- session loop
def run_session(env: Any, driver: Any, pacer: RealTimePacer | None = None, max_steps: int | None = None,
                seed: int | None = None, log: SessionLog | None = None, view: Any = None,
                feedback: Any = None) -> SessionLog:
    """Drive one episode with a (human) driver, paced in real time; pause freezes the env.

    The driver's ``paused`` / ``quit_requested`` attributes (if any) are honoured after each ``predict``.
    ``view`` (optional): an object with ``draw(env, info, paused)`` called after every step and while paused
    (e.g. :class:`sharedenv.envs.view.DriverView`). ``feedback`` (optional): an object with ``update(torque)``
    [N·m] and ``stop()`` (e.g. :class:`sharedenv.drivers.forcefeedback.ForceFeedback`): it gets the EPS motor
    torque ``info["torque_motor"]`` after every step (0 while paused) and is stopped when the episode ends,
    on ESC and on any exception.
    Returns the session log with the env's episode log attached (``env.unwrapped.episode_log``, if present);
    ``meta`` gains steps, seed, overruns, ``completed`` (the episode ended or reached ``max_steps``, not
    stopped by the driver) and ``frame_timing`` (:func:`frame_timing` of the pacer's ticks, with a pacer).
    """
    log = SessionLog() if log is None else log
    obs, info = env.reset(seed=seed)
    driver.reset(seed)
    if pacer is not None:
        pacer.start()
    steps = 0
    t = 0.0
    dt = getattr(driver, "dt", 0.05)
    completed = False
    try:
        while True:
            if max_steps is not None and steps >= max_steps:
                completed = True
                break
            action, _ = driver.predict(obs)
            if getattr(driver, "quit_requested", False):
                break
            paused = bool(getattr(driver, "paused", False))
            if paused:
                if feedback is not None:
                    feedback.update(0.0)
                if getattr(env, "render_mode", None) == "human":
                    env.render()
            else:
                obs, _, terminated, truncated, info = env.step(action)
                steps += 1
                t += dt
                a = np.asarray(action, dtype=np.float64).reshape(-1)
                log.record(t, float(a[0]), obs, info, pedal=float(a[1]) if a.size > 1 else 0.0)
                if feedback is not None:
                    feedback.update(float(info.get("torque_motor", 0.0)))
                if terminated or truncated:
                    completed = True
            if view is not None:
                view.draw(env, info, paused)
            if completed:
                break
            if pacer is not None:
                pacer.wait()
    finally:
        if feedback is not None:
            feedback.stop()
        episode = getattr(env.unwrapped, "episode_log", None)
        if isinstance(episode, EpisodeLog):
            log.episode = episode
        log.meta.update(steps=steps, seed=seed, overruns=pacer.overruns if pacer else 0, completed=completed)
        if pacer is not None:
            log.meta["frame_timing"] = pacer.statistics()
    return log


def session_kpis(log: SessionLog) -> dict[str, Any] | None:
    """The session's KPIs (``sharedenv.kpi.episode_kpis`` of its episode log as a dict), None if unavailable."""
    if log.episode is None or not len(log.episode):
        return None
    try:
        from sharedenv.kpi import episode_kpis
    except ImportError:
        return None
    kpis = episode_kpis(log.episode)
    return kpis.as_dict() if hasattr(kpis, "as_dict") else dict(vars(kpis))


def format_kpis(kpis: Mapping[str, Any] | None, steps: int = 0) -> list[str]:
    """The session's KPIs as lines for people (units, outcomes in words, crashes explained).

    ``crashes`` (Tables 3-4) counts crashes *inside* the use case's events (a correction of the lane position,
    an evasion around the motorcycle); a collision outside every event (e.g. with the truck ahead) ends the
    episode (``crashed``) but is no event crash, and the lines say so.
    """
    if kpis is None:
        return [f"{steps} steps (no episode log)"]

    def num(key: str, fmt: str, unit: str) -> str:
        v = kpis.get(key)
        return "-" if v is None else f"{format(float(v), fmt)} {unit}".rstrip()

    events = kpis.get("events") or []
    outcomes: dict[str, int] = {}
    for e in events:
        outcome = "crash" if e.get("crash") else "near miss" if e.get("near_miss") else \
            "off road" if e.get("off_road") else "safe"
        outcomes[outcome] = outcomes.get(outcome, 0) + 1
    counts = kpis.get("counts") or {}
    lines = [f"duration {num('duration', '.1f', 's')} ({kpis.get('steps', steps)} steps)",
             f"events {len(events)}" + (": " + ", ".join(f"{n} {o}" for o, n in outcomes.items())
                                         if outcomes else " (the critical situation did not occur)")]
    if kpis.get("crashed"):
        if counts.get("crashes", 0):
            lines.append("the episode ended in a crash during an event (counted in 'crashes')")
        else:
            lines.append("the episode ended in a collision outside every event (e.g. with the truck ahead): "
                         "not counted in 'crashes', which counts crashes during events")
    if kpis.get("road_departure"):
        lines.append("the car left the paved road (road departure)")
    lines += [f"driver effort (RMS torque) {num('driver_effort', '.2f', 'N·m')}",
              f"conflict time (driver against motor) {num('conflict_time', '.1f', 's')}",
              f"authority lambda mean {num('authority_mean', '.1f', 'N·m')}, max {num('authority_max', '.1f', 'N·m')}",
              f"smallest time to lane crossing {num('tlc_min', '.2f', 's')}"]
    return lines


def _print_kpis(log: SessionLog) -> None:
    print(f"session ({len(log)} steps):")
    for line in format_kpis(session_kpis(log), len(log)):
        print(f"  {line}")
