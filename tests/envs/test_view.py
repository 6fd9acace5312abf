"""The driver's view, headless: non-blank perspective frames, Koschmieder fog that follows the visibility,
dashboard, PAUSED banner, crash explanations, the window."""

import os

os.environ["SDL_VIDEODRIVER"] = "offscreen"

import math  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from sharedenv.envs.render import COLORS  # noqa: E402
from sharedenv.envs.view import (  # noqa: E402
    CAMERAS,
    FOG_RGB,
    DriverView,
    Window,
    crash_explanation,
    fog_factor,
)
from sharedenv.world.sampling import sample_episode  # noqa: E402
from sharedenv.world.scenario import load_scenario  # noqa: E402
from sharedenv.world.world import World  # noqa: E402

SIZE = (480, 270)
OVERLAY = {"authority": 8.0, "torque_motor": 3.0, "torque_driver": -2.0, "mode": "intervene", "speed": 25.0,
           "t": 3.0}


def _world(name: str = "corrective", seed: int = 0, **overrides) -> World:
    cfg = load_scenario(name, overrides=overrides or None)
    return World(cfg, sample_episode(cfg, np.random.default_rng(seed)))


def _pose(world: World) -> tuple[float, float, float]:
    return world.road.to_world(world.ego.s, world.ego.l)


def test_fog_factor_is_koschmieder_with_the_five_percent_threshold() -> None:
    assert fog_factor(0.0, 100.0) == pytest.approx(0.0)
    assert fog_factor(100.0, 100.0) == pytest.approx(0.95)
    assert fog_factor(50.0, 100.0) == pytest.approx(1.0 - math.sqrt(0.05))
    assert np.all(np.diff(fog_factor(np.linspace(0, 500, 50), 120.0)) > 0)


@pytest.mark.parametrize("view", ["chase", "first-person", "top-down"])
def test_frames_are_not_blank_and_keep_their_shape(view: str) -> None:
    world = _world("evasive_curved")
    v = DriverView(world.road, view, size=SIZE)
    frames = []
    s, speed = world.ego.s, world.ego.speed
    for _ in range(3):
        s += speed * 0.5
        world.step(0.5, s, 0.0, speed)
        frames.append(v.render(world, _pose(world), OVERLAY))
    v.close()
    for f in frames:
        assert f is not None and f.shape == (SIZE[1], SIZE[0], 3) and f.dtype == np.uint8
        packed = (f[..., 0].astype(np.int32) << 16) | (f[..., 1].astype(np.int32) << 8) | f[..., 2]
        assert f.std() > 10.0 and len(np.unique(packed)) > 20
    assert not np.array_equal(frames[0], frames[-1])


def _lane_pixel(view: DriverView, world: World, distance: float) -> np.ndarray:
    """The screen position of the oncoming-lane centre ``distance`` m ahead of the camera (the ego lane is
    hidden behind the ego in the chase view)."""
    cam = CAMERAS[view.view]
    cpose = cam.place(_pose(world))
    s = world.ego.s - cam.back + distance
    x, y, _ = world.road.to_world(s, world.road.lane_width)
    xy, _ = cam.project(cpose, np.array([[x, y, 0.0]]), SIZE)
    return xy[0]


@pytest.mark.parametrize("visibility", [60.0, 150.0])
def test_fog_band_matches_the_visibility(visibility: float) -> None:
    world = _world("corrective", driver={"visibility": [visibility, visibility]}, oncoming={"count": 0})
    world.users = []
    v = DriverView(world.road, "chase", size=SIZE, legend=False)
    frame = v.render(world, _pose(world), {"visibility": visibility}).astype(int)
    asphalt = np.array(COLORS["asphalt"])
    for factor in (0.25, 0.5, 1.0):                 # Koschmieder: at d = V the asphalt keeps 5 % of its contrast
        u, row = _lane_pixel(v, world, factor * visibility)
        got = frame[int(round(row)), int(u)]
        k = float(fog_factor(factor * visibility, visibility))
        share = float(np.mean((got - asphalt) / (np.array(FOG_RGB) - asphalt)))   # the fog share seen
        assert share == pytest.approx(k, abs=0.04), factor

def test_fog_band_moves_with_the_visibility() -> None:
    rows = []
    for vis in (50.0, 100.0, 300.0):
        world = _world("corrective", driver={"visibility": [vis, vis]}, oncoming={"count": 0})
        world.users = []
        v = DriverView(world.road, "chase", size=SIZE, legend=False)
        f = v.render(world, _pose(world), {"visibility": vis}).astype(int)
        scene = f[: SIZE[1] - 80]                                      # above the dashboard
        foggy = (np.abs(scene - np.array(FOG_RGB)).max(axis=2) <= 8).mean(axis=1) > 0.9
        rows.append(int(np.nonzero(foggy)[0].max()))                  # lowest fully fogged row
    assert rows[0] > rows[1] > rows[2]                                 # thicker fog: the haze comes closer


def test_dashboard_banner_and_crash_explanation() -> None:
    world = _world("corrective")
    v = DriverView(world.road, "chase", size=SIZE)
    plain = v.render(world, _pose(world), OVERLAY)
    paused = v.render(world, _pose(world), OVERLAY, paused=True)
    band = slice(int(0.45 * SIZE[1]), int(0.45 * SIZE[1]) + 40)
    assert np.abs(plain[band].astype(int) - paused[band]).max() > 100       # the PAUSED banner
    changed = v.render(world, _pose(world), dict(OVERLAY, speed=5.0, torque_motor=-6.0))
    assert not np.array_equal(changed[-78:], plain[-78:])                   # the dashboard shows the values
    assert crash_explanation(world) == ""
    truck = next(u for u in world.users if u.kind == "truck")
    world.update(truck.s, truck.l, world.ego.speed)                         # the ego inside the truck
    assert crash_explanation(world) == "CRASH: collision with the truck ahead"
    world.users = [u for u in world.users if u is not truck]
    world.update(world.ego.s, -8.0, world.ego.speed)
    assert "ROAD DEPARTURE" in crash_explanation(world)


def test_window_is_resizable_and_shows_the_frames() -> None:
    import pygame

    world = _world("corrective")
    win = Window(SIZE)
    try:
        v = DriverView(None, "chase", window=win)
        assert v.render(world, _pose(world), OVERLAY) is None                # shown, not returned
        shown = pygame.surfarray.array3d(pygame.display.get_surface())
        assert shown.std() > 10.0
        pygame.display.set_mode((640, 480), pygame.RESIZABLE)                # the user resized the window
        v.render(world, _pose(world), OVERLAY)
        assert pygame.display.get_surface().get_size() == (640, 480)
        assert pygame.surfarray.array3d(pygame.display.get_surface()).std() > 10.0
    finally:
        win.close()
