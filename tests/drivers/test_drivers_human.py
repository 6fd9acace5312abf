"""Human drivers, headless: key / joystick mapping with injected events, real-time pacing with a fake clock,
session-log round trip, the session loop with pause / quit, and the ``play`` argument parser."""

from __future__ import annotations

import os

os.environ["SDL_VIDEODRIVER"] = "offscreen"  # before pygame is imported (``dummy`` makes highway-env draw black)

import argparse  # noqa: E402

import numpy as np  # noqa: E402
import pygame  # noqa: E402
import pytest  # noqa: E402

from sharedenv.cli.play import add_parser  # noqa: E402
from sharedenv.config import ConfigError  # noqa: E402
from sharedenv.drivers import Driver  # noqa: E402
from sharedenv.drivers.human import (  # noqa: E402
    INFO_KEYS,
    JoystickDriver,
    JoystickMapping,
    KeyboardDriver,
    KeyboardMapping,
    RealTimePacer,
    SessionLog,
    run_session,
)
from sharedenv.episode_log import LOG_COLUMNS, EpisodeLog  # noqa: E402
from sharedenv.observation import OBS_SIZE  # noqa: E402

OBS = np.zeros(OBS_SIZE, dtype=np.float32)


@pytest.fixture()
def pg():
    pygame.display.init()
    pygame.display.set_mode((64, 64))
    pygame.event.clear()
    yield pygame
    pygame.display.quit()


def key(pg, kind, k):
    pg.event.post(pg.event.Event(kind, key=k))


# ------------------------------------------------------------------ keyboard
def test_keyboard_mapping_is_rate_limited_and_self_centring():
    m = KeyboardMapping(rate=2.0, centering_rate=4.0)
    c = 0.0
    for _ in range(3):
        c = m.update(c, left=True, right=False, dt=0.05)
    assert c == pytest.approx(0.3)
    for _ in range(20):
        c = m.update(c, True, False, 0.05)
    assert c == pytest.approx(1.0)  # saturates at the limit
    c = m.update(c, False, False, 0.05)
    assert c == pytest.approx(0.8)  # centring at 4 /s
    c = m.update(c, True, True, 0.05)
    assert c == pytest.approx(0.6)  # both keys: centring too
    c = m.update(0.0, False, True, 0.05)
    assert c == pytest.approx(-0.1)
    with pytest.raises(ConfigError, match="rate"):
        KeyboardMapping(rate=0.0)


def test_keyboard_driver_reads_posted_key_events(pg):
    d = KeyboardDriver(KeyboardMapping(rate=1.0, centering_rate=2.0))
    assert isinstance(d, Driver)
    key(pg, pg.KEYDOWN, pg.K_LEFT)
    actions = [float(d.predict(OBS)[0][0]) for _ in range(4)]
    assert actions == pytest.approx([0.05, 0.10, 0.15, 0.20])  # + left, 1 /s
    key(pg, pg.KEYUP, pg.K_LEFT)
    a, _ = d.predict(OBS)
    assert float(a[0]) == pytest.approx(0.10)  # released: back toward 0 at 2 /s
    key(pg, pg.KEYDOWN, pg.K_d)  # D steers right
    for _ in range(10):
        a, _ = d.predict(OBS)
    assert float(a[0]) < 0.0
    assert a.dtype == np.float32 and a.shape == (1,)


def test_pause_freezes_the_command_and_escape_quits(pg):
    d = KeyboardDriver()
    key(pg, pg.KEYDOWN, pg.K_LEFT)
    a1 = float(d.predict(OBS)[0][0])
    key(pg, pg.KEYDOWN, pg.K_p)
    a2 = float(d.predict(OBS)[0][0])
    assert d.paused and a2 == a1
    key(pg, pg.KEYUP, pg.K_p)
    key(pg, pg.KEYDOWN, pg.K_SPACE)  # space toggles too
    d.predict(OBS)
    assert not d.paused
    key(pg, pg.KEYDOWN, pg.K_ESCAPE)
    d.predict(OBS)
    assert d.quit_requested
    d.reset()
    assert not d.quit_requested and d.command == 0.0 and not d.held


def test_window_close_quits(pg):
    d = KeyboardDriver()
    pg.event.post(pg.event.Event(pg.QUIT))
    d.predict(OBS)
    assert d.quit_requested


# ------------------------------------------------------------------ joystick
class FakeJoystick:
    def __init__(self) -> None:
        self.axes = [0.0, 0.0]
        self.buttons = [False] * 8

    def get_axis(self, i: int) -> float:
        return self.axes[i]

    def get_button(self, i: int) -> bool:
        return self.buttons[i]


@pytest.mark.parametrize("raw, expected", [(0.0, 0.0), (0.04, 0.0), (-0.04, 0.0), (1.0, -1.0), (-1.0, 1.0),
                                           (0.525, -0.5), (-0.525, 0.5)])
def test_joystick_mapping_deadzone_and_sign(raw, expected):
    assert JoystickMapping(deadzone=0.05).map(raw) == pytest.approx(expected)


def test_joystick_mapping_gain_invert_and_clip():
    assert JoystickMapping(gain=2.0, deadzone=0.0).map(0.3) == pytest.approx(-0.6)
    assert JoystickMapping(gain=2.0, deadzone=0.0).map(0.8) == -1.0
    assert JoystickMapping(invert=True, deadzone=0.0).map(0.3) == pytest.approx(0.3)
    with pytest.raises(ConfigError, match="deadzone"):
        JoystickMapping(deadzone=1.0)


def test_joystick_driver_with_a_fake_device(pg):
    js = FakeJoystick()
    d = JoystickDriver(js, JoystickMapping(axis=1, deadzone=0.0))
    js.axes[1] = -0.25  # stick left
    assert float(d.predict(OBS)[0][0]) == pytest.approx(0.25)
    js.buttons[7] = True  # Start: pause (edge-triggered, held does not toggle again)
    d.predict(OBS)
    d.predict(OBS)
    assert d.paused
    js.buttons[7] = False
    d.predict(OBS)
    js.buttons[7] = True
    d.predict(OBS)
    assert not d.paused
    js.buttons[6] = True
    d.predict(OBS)
    assert d.quit_requested


def test_joystick_events_through_pygame_queue(pg):
    d = JoystickDriver(FakeJoystick())
    key(pg, pg.KEYDOWN, pg.K_ESCAPE)
    d.predict(OBS)
    assert d.quit_requested


# ------------------------------------------------------------------ pacing
class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0
        self.slept: list[float] = []

    def __call__(self) -> float:
        return self.now

    def sleep(self, dt: float) -> None:
        self.slept.append(dt)
        self.now += dt


def test_pacer_sleeps_the_rest_of_each_period():
    clock = FakeClock()
    pacer = RealTimePacer(0.05, clock=clock, sleep=clock.sleep)
    pacer.start()
    for work in (0.01, 0.03, 0.0):
        clock.now += work
        pacer.wait()
    assert clock.slept == pytest.approx([0.04, 0.02, 0.05])
    assert clock.now == pytest.approx(100.15)  # three ticks, no drift
    assert pacer.overruns == 0 and pacer.ticks == 3


def test_pacer_catches_small_lateness_and_drops_large_overruns():
    clock = FakeClock()
    pacer = RealTimePacer(0.05, clock=clock, sleep=clock.sleep)
    pacer.start()
    clock.now += 0.07  # 20 ms late: no sleep, next tick keeps the schedule
    assert pacer.wait() == 0.0
    clock.now += 0.01
    pacer.wait()
    assert clock.slept == pytest.approx([0.02]) and clock.now == pytest.approx(100.10)
    clock.now += 0.30  # a long stall: restart the schedule from now
    pacer.wait()
    assert pacer.overruns == 1
    clock.now += 0.01
    pacer.wait()
    assert clock.slept[-1] == pytest.approx(0.04)
    with pytest.raises(ValueError):
        RealTimePacer(0.0)


# ------------------------------------------------------------------ session log and loop
def synthetic_episode(n: int) -> EpisodeLog:
    cols = {k: np.linspace(0.0, 1.0, n) for k in LOG_COLUMNS}
    return EpisodeLog.from_columns(cols, meta={"scenario": "corrective", "seed": 3})


def test_session_log_round_trips(tmp_path):
    log = SessionLog({"device": "keyboard"})
    rng = np.random.default_rng(0)
    for k in range(5):
        info = {"authority": 4.0, "torque_mpc": 0.1 * k, "mode": "intervene", "crashed": False, "e_y": -0.2,
                "ttc": float("inf")}
        log.record(0.05 * (k + 1), float(rng.uniform(-1, 1)), rng.normal(size=OBS_SIZE), info)
    log.episode = synthetic_episode(5)
    path = log.save(tmp_path / "session.npz")
    assert SessionLog.episode_path(path).is_file()
    back = SessionLog.load(path)
    assert back.meta == {"device": "keyboard"}
    assert back.t == log.t and back.action == log.action
    assert np.array_equal(np.array(back.obs), np.array(log.obs))
    assert set(back.info) == set(INFO_KEYS)
    assert back.info["mode"] == [1.0] * 5  # MODE_CODES["intervene"]
    assert np.isnan(back.info["dtc"]).all() and back.info["ttc"] == [float("inf")] * 5
    assert back.episode is not None and back.episode.digest() == log.episode.digest()


class FakeEnv:
    """A 1-D env: the observation's e_y integrates the action; it ends after ``n`` steps."""

    render_mode = None

    def __init__(self, n: int = 10) -> None:
        self.n = n
        self.unwrapped = self
        self.episode_log = synthetic_episode(3)

    def reset(self, seed=None):
        self.k = 0
        self.obs = np.zeros(OBS_SIZE, dtype=np.float32)
        return self.obs.copy(), {}

    def step(self, action):
        self.k += 1
        self.obs[0] += float(action[0])
        return self.obs.copy(), 0.0, False, self.k >= self.n, {"authority": 1.0, "mode": "assist"}


def test_run_session_logs_every_step_and_pause_freezes_the_env(pg):
    clock = FakeClock()
    d = KeyboardDriver(KeyboardMapping(rate=1.0))
    env = FakeEnv(n=6)
    key(pg, pg.KEYDOWN, pg.K_LEFT)
    key(pg, pg.KEYDOWN, pg.K_p)  # paused from the first tick: nothing is stepped ...
    stepped = []

    class Driver_:  # unpause after three paused ticks
        def __init__(self):
            self.inner, self.calls = d, 0
            self.dt = 0.05

        def reset(self, seed=None):
            self.inner.reset(seed)

        def predict(self, obs):
            self.calls += 1
            if self.calls == 4:
                key(pg, pg.KEYDOWN, pg.K_p)
            out = self.inner.predict(obs)
            stepped.append(self.inner.paused)
            return out

        @property
        def paused(self):
            return self.inner.paused

        @property
        def quit_requested(self):
            return self.inner.quit_requested

    log = run_session(env, Driver_(), RealTimePacer(0.05, clock=clock, sleep=clock.sleep), seed=3)
    assert stepped[:3] == [True, True, True] and len(log) == 6
    assert log.t == pytest.approx([0.05 * (k + 1) for k in range(6)])
    assert log.action == pytest.approx([0.05 * (k + 1) for k in range(6)])  # the held key ramps at 1 /s
    assert log.info["authority"] == [1.0] * 6 and log.episode is env.episode_log
    assert log.meta["steps"] == 6 and log.meta["seed"] == 3
    assert clock.now == pytest.approx(100.0 + 0.05 * 8)  # 3 paused + 6 stepped ticks, no wait after the last


def test_run_session_stops_on_quit_and_max_steps(pg):
    d = KeyboardDriver()
    assert len(run_session(FakeEnv(n=50), d, max_steps=4)) == 4
    key(pg, pg.KEYDOWN, pg.K_ESCAPE)
    assert len(run_session(FakeEnv(n=50), d)) == 0


def test_play_parser():
    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["play", "evasive", "--device", "joystick", "--arbitration", "rules", "--seed", "4",
                              "--out", "s.npz", "--max-steps", "10", "--deadzone", "0.1", "--invert"])
    assert (args.use_case, args.device, args.arbitration, args.seed, args.out, args.max_steps) == (
        "evasive", "joystick", "rules", 4, "s.npz", 10)
    assert args.deadzone == 0.1 and args.invert and callable(args.func)
    with pytest.raises(SystemExit):
        parser.parse_args(["play", "highway"])


def test_play_command_runs_the_env_headless_and_saves_a_loadable_session(tmp_path, capsys):
    pytest.importorskip("sharedenv.envs.shared_control")
    from sharedenv.cli.main import main

    out = tmp_path / "session.npz"
    assert main(["play", "evasive", "--max-steps", "6", "--seed", "2", "--out", str(out), "--end-screen", "0.1",
                 "--size", "480x270"]) == 0
    log = SessionLog.load(out)
    assert len(log) == 6 and log.meta["env_id"] == "sharedenv/Evasive-v1" and log.meta["seed"] == 2
    assert log.episode is not None and len(log.episode) == 6
    assert np.array_equal(log.episode["action"], np.array(log.action))
    text = capsys.readouterr().out
    assert "session (6 steps)" in text and "frame timing: " in text
    assert log.meta["completed"] is True and log.meta["frame_timing"]["frames"] == 6


def test_play_command_reports_bad_arguments_with_exit_code_2(capsys):
    pytest.importorskip("sharedenv.envs.shared_control")
    from sharedenv.cli.main import main

    assert main(["play", "evasive", "--arbitration", "no-such-arbitration", "--max-steps", "1"]) == 2
    assert "no-such-arbitration" in capsys.readouterr().err
    pygame.joystick.init()
    if pygame.joystick.get_count() == 0:
        assert main(["play", "evasive", "--device", "joystick", "--max-steps", "1"]) == 2
        assert "no joystick" in capsys.readouterr().err


# ------------------------------------------------------------------ the pedal of the "+pedal" modes
def test_keyboard_pedal_in_the_pedal_modes_only(pg):
    d = KeyboardDriver(KeyboardMapping(rate=1.0, centering_rate=2.0), action_mode="angle+pedal")
    key(pg, pg.KEYDOWN, pg.K_UP)
    key(pg, pg.KEYDOWN, pg.K_LEFT)
    actions = [d.predict(OBS)[0] for _ in range(3)]
    assert all(a.shape == (2,) for a in actions)
    assert [float(a[1]) for a in actions] == pytest.approx([0.05, 0.10, 0.15])   # accelerator, 1 /s
    assert [float(a[0]) for a in actions] == pytest.approx([0.05, 0.10, 0.15])   # steering unchanged
    key(pg, pg.KEYUP, pg.K_UP)
    key(pg, pg.KEYDOWN, pg.K_s)                                                  # S brakes
    for _ in range(10):
        a, _ = d.predict(OBS)
    assert float(a[1]) < 0.0
    one_d = KeyboardDriver(action_mode="angle")
    key(pg, pg.KEYDOWN, pg.K_UP)
    assert one_d.predict(OBS)[0].shape == (1,)


def test_joystick_pedal_axis_gives_the_pedal_and_none_leaves_it_to_the_acc(pg):
    js = FakeJoystick()
    d = JoystickDriver(js, JoystickMapping(axis=0, deadzone=0.0), action_mode="torque+pedal",
                       pedal_mapping=JoystickMapping(axis=1, deadzone=0.0))
    js.axes[0], js.axes[1] = 0.5, -0.4          # stick right, pedal stick up
    a, _ = d.predict(OBS)
    assert a.shape == (2,) and float(a[0]) == pytest.approx(-0.5) and float(a[1]) == pytest.approx(0.4)
    no_pedal = JoystickDriver(js, JoystickMapping(axis=0, deadzone=0.0), action_mode="angle+pedal")
    assert float(no_pedal.predict(OBS)[0][1]) == 0.0


def test_session_log_keeps_the_pedal_and_loads_logs_without_one(tmp_path):
    log = SessionLog({"env_id": "x"})
    log.record(0.05, 0.2, OBS, {"mode": "assist"}, pedal=-0.5)
    log.record(0.10, 0.1, OBS, {"mode": "assist"})
    back = SessionLog.load(log.save(tmp_path / "s.npz"))
    assert back.pedal == [-0.5, 0.0] and back.action == pytest.approx([0.2, 0.1])
    old = dict(np.load(tmp_path / "s.npz"))                 # a log written before the pedal column
    del old["pedal"]
    np.savez(tmp_path / "old.npz", **old)
    assert SessionLog.load(tmp_path / "old.npz").pedal == [0.0, 0.0]


def test_play_command_in_a_pedal_mode_records_the_pedal(tmp_path):
    pytest.importorskip("sharedenv.envs.shared_control")
    from sharedenv.cli.main import main

    out = tmp_path / "session.npz"
    assert main(["play", "corrective", "--action-mode", "angle+pedal", "--max-steps", "5", "--out", str(out)]) == 0
    log = SessionLog.load(out)
    assert len(log) == 5 and log.meta["action_mode"] == "angle+pedal"
    assert log.episode is not None
    assert np.array_equal(log.episode["pedal"], np.array(log.pedal)) and np.array_equal(
        log.episode["action"], np.array(log.action))
