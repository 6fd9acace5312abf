"""A driver's view for people: a perspective (chase or first-person) picture of the road drawn with pygame,
fog as distance-dependent haze, a dashboard, a key legend, a PAUSED banner and crash explanations.

Camera (pinhole): a point with forward distance f, leftward offset y and height z above the road, seen from a
camera at height h pitched down by θ, lands at depth d = f·cosθ − (z − h)·sinθ on the screen at
u = W/2 − F·y/d, v = H/2 − F·(f·sinθ + (z − h)·cosθ)/d with the focal length F = (W/2)/tan(fov/2).
"chase": 9 m behind the ego's centre, 3 m high, θ = 7°; "first-person": the driver's eye (0.3 m behind the
centre, 0.35 m left of it, 1.2 m high), θ = 2°, with the car's bonnet drawn.

Fog: Koschmieder's law (Koschmieder 1924, Beitr. Phys. freien Atmos. 12:33-53; WMO No. 8, 2018, Sec. 9.1): the
apparent colour at distance d is c·e^(−σd) + c_fog·(1 − e^(−σd)) with the extinction coefficient σ = −ln(0.05)/V
= 3.0/V, so the contrast of an object at the scenario's visibility V (``world.spec.visibility``, the distance
beyond which the driver model sees nothing) has fallen to the 5 % threshold of the meteorological optical
range: a person sees about what the simulated drivers see. The sky is fogged at the draw distance.

:class:`Window` is the pygame window (resizable, F11 toggles full screen; the picture is drawn at a fixed
logical size and scaled to the window). :class:`DriverView` draws frames ("chase", "first-person" or
"top-down", the latter with :class:`sharedenv.envs.render.Renderer`) and serves as the ``view`` of
:func:`sharedenv.drivers.human.run_session`. Headless tests use ``SDL_VIDEODRIVER=offscreen`` or ``dummy``
and the "rgb_array" mode.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from sharedenv.envs.render import COLORS, Renderer
from sharedenv.world.road import TwoWayRoad

__all__ = ["VIEWS", "FOG_CONTRAST", "fog_factor", "Camera", "CAMERAS", "Window", "DriverView",
           "crash_explanation", "KEY_LEGEND"]

VIEWS = ("chase", "first-person", "top-down")
FOG_CONTRAST = 0.05
"""Contrast threshold that defines the meteorological optical range (WMO No. 8) [-]."""
SKY = (150, 190, 230)
FOG_RGB = (205, 208, 212)
"""Colour of the haze (daylight fog) [RGB]."""
_HEIGHTS = {"truck": 3.6, "car": 1.5, "motorcycle": 1.5, "ego": 1.45}
"""Box heights of the road users [m] (the motorcycle with its rider)."""
DRAW_DISTANCE = 600.0
"""Road drawn up to this distance ahead of the camera [m]."""
KEY_LEGEND = ("LEFT/RIGHT or A/D: steer", "UP/DOWN or W/S: pedal (+pedal)", "P / SPACE: pause",
              "F11: full screen", "K: force feedback off", "ESC: quit")
"""The key legend shown in the corner of the driver's view."""


def fog_factor(distance: float | np.ndarray, visibility: float) -> float | np.ndarray:
    """Share of the fog colour at ``distance`` [m] for the visibility ``visibility`` [m] (Koschmieder):
    1 − exp(ln(FOG_CONTRAST)·d/V); equals 1 − FOG_CONTRAST at d = V."""
    return 1.0 - np.exp(math.log(FOG_CONTRAST) * np.asarray(distance, dtype=float) / max(visibility, 1e-6))


def _blend(color: Sequence[int], k: float) -> tuple[int, int, int]:
    return tuple(int(round(c + (f - c) * k)) for c, f in zip(color, FOG_RGB, strict=True))  # type: ignore


class Camera:
    """A pinhole camera fixed to the ego (see the module docstring)."""

    def __init__(self, back: float, left: float, height: float, pitch_deg: float, fov_deg: float = 70.0) -> None:
        self.back, self.left, self.height = back, left, height
        self.pitch = math.radians(pitch_deg)
        self.fov = math.radians(fov_deg)

    def place(self, pose: tuple[float, float, float]) -> tuple[float, float, float]:
        x, y, psi = pose
        c, s = math.cos(psi), math.sin(psi)
        return x - self.back * c - self.left * s, y - self.back * s + self.left * c, psi

    def project(self, cam: tuple[float, float, float], pts: np.ndarray, size: tuple[int, int]
                ) -> tuple[np.ndarray, np.ndarray]:
        """World points (N, 3: x, y, z) -> screen (N, 2) [px] and depth (N,) [m]."""
        cx, cy, psi = cam
        w, h = size
        dx, dy = pts[:, 0] - cx, pts[:, 1] - cy
        c, s = math.cos(psi), math.sin(psi)
        fwd = dx * c + dy * s
        lat = -dx * s + dy * c
        up = pts[:, 2] - self.height
        cp, sp = math.cos(self.pitch), math.sin(self.pitch)
        depth = fwd * cp - up * sp
        yc = fwd * sp + up * cp
        focal = 0.5 * w / math.tan(0.5 * self.fov)
        d = np.maximum(depth, 1e-3)
        return np.stack([0.5 * w - focal * lat / d, 0.5 * h - focal * yc / d], axis=1), depth

    def horizon(self, size: tuple[int, int]) -> float:
        """Screen row of the horizon [px]."""
        focal = 0.5 * size[0] / math.tan(0.5 * self.fov)
        return 0.5 * size[1] - focal * math.tan(self.pitch)


CAMERAS: dict[str, Camera] = {
    "chase": Camera(back=9.0, left=0.0, height=3.0, pitch_deg=7.0),
    "first-person": Camera(back=0.3, left=0.35, height=1.2, pitch_deg=2.0),
}


def crash_explanation(world: Any) -> str:
    """Why the episode ended, in words: the road user hit (truck ahead, oncoming car, motorcycle) or the road
    departure; "" when neither."""
    if getattr(world, "crashed", False):
        for u, d in zip(world.users, getattr(world, "dtcs", []), strict=False):
            if d <= 0.0:
                what = {"truck": "the truck ahead", "motorcycle": "the motorcycle"}.get(
                    u.kind, "an oncoming car" if u.direction == -1 else "the car ahead")
                return f"CRASH: collision with {what}"
        return "CRASH: collision"
    if float(getattr(world, "road_departure", 0.0)) > 0.0:
        return "ROAD DEPARTURE: the car left the paved road"
    return ""


class Window:
    """The pygame window: resizable, F11 toggles full screen; frames drawn at a logical size are scaled to it.

    Args:
        size: logical frame size (width, height) [px]; also the initial window size.
        fullscreen: start in full screen.
        title: window caption.
    """

    def __init__(self, size: tuple[int, int] = (1280, 720), fullscreen: bool = False,
                 title: str = "sharedenv") -> None:
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        import pygame

        self.pg = pygame
        pygame.display.init()
        pygame.font.init()
        pygame.display.set_caption(title)
        self.size = (int(size[0]), int(size[1]))
        self.fullscreen = False
        self.screen = pygame.display.set_mode(self.size, pygame.RESIZABLE)
        self.canvas = pygame.Surface(self.size)
        self._f11_down = False
        if fullscreen:
            self.toggle_fullscreen()

    def toggle_fullscreen(self) -> None:
        pg = self.pg
        self.fullscreen = not self.fullscreen
        flags = pg.FULLSCREEN if self.fullscreen else pg.RESIZABLE
        self.screen = pg.display.set_mode((0, 0) if self.fullscreen else self.size, flags)

    def handle(self, event: Any) -> None:
        """React to a window event (F11 key down)."""
        if event.type == self.pg.KEYDOWN and event.key == self.pg.K_F11:
            self.toggle_fullscreen()

    def present(self) -> None:
        """Scale the canvas to the window (keeping its aspect) and show it; F11 read from the key state."""
        pg = self.pg
        if pg.key.get_focused():
            down = bool(pg.key.get_pressed()[pg.K_F11])
            if down and not self._f11_down:
                self.toggle_fullscreen()
            self._f11_down = down
        screen = pg.display.get_surface() or self.screen
        sw, sh = screen.get_size()
        k = min(sw / self.size[0], sh / self.size[1])
        w, h = max(1, int(self.size[0] * k)), max(1, int(self.size[1] * k))
        screen.fill((0, 0, 0))
        screen.blit(pg.transform.smoothscale(self.canvas, (w, h)) if (w, h) != self.size else self.canvas,
                    ((sw - w) // 2, (sh - h) // 2))
        pg.display.flip()

    def close(self) -> None:
        self.pg.display.quit()


class DriverView:
    """Draws the driver's view of a world; ``draw(env, info, paused)`` is the session loop's hook.

    Args:
        road: the road (None: the drawn world's road, taken at the first frame).
        view: "chase", "first-person" or "top-down".
        size: frame size (width, height) [px].
        window: a :class:`Window` to show the frames in (None: frames are only returned, "rgb_array").
        legend: show the key legend.
    """

    def __init__(self, road: TwoWayRoad | None = None, view: str = "chase", size: tuple[int, int] = (1280, 720),
                 window: Window | None = None, legend: bool = True) -> None:
        if view not in VIEWS:
            raise ValueError(f"view = {view!r}; allowed one of {VIEWS}")
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        import pygame

        pygame.font.init()
        self.pg = pygame
        self.road = road
        self.view = view
        self.size = window.size if window is not None else (int(size[0]), int(size[1]))
        self.window = window
        self.legend = legend
        self.camera = CAMERAS.get(view)
        self._fonts = {k: pygame.font.Font(None, px) for k, px in (("small", 22), ("big", 44), ("huge", 96))}
        self._top: Renderer | None = None
        self._background: tuple[float, Any] | None = None
        self.surface = window.canvas if window is not None else pygame.Surface(self.size)

    # ---------------------------------------------------------------- session hook
    def draw(self, env: Any, info: Mapping[str, Any] | None = None, paused: bool = False) -> np.ndarray | None:
        """Draw the env's current state (``env.unwrapped.view_state()``); show it when there is a window."""
        world, pose, overlay = env.unwrapped.view_state()
        return self.render(world, pose, overlay, paused=paused)

    def render(self, world: Any, pose: tuple[float, float, float], overlay: Mapping[str, Any] | None = None,
               paused: bool = False) -> np.ndarray | None:
        """One frame: scene, dashboard, legend, banners. Returns (H, W, 3) uint8 without a window."""
        overlay = dict(overlay or {})
        surf = self.surface
        if self.road is None or self.road is not world.road:
            self.road = world.road
            self.close()
            self._background = None
        if self.view == "top-down":
            self._top_down(world, pose, overlay)
        else:
            self._perspective(world, pose, float(overlay.get("visibility", world.spec.visibility)))
        self._dashboard(overlay)
        if self.legend:
            self._legend()
        text = crash_explanation(world)
        if text:
            self._banner(text, COLORS["crashed"], 0.3)
        if paused:
            self._banner("PAUSED  (P to continue)", (255, 255, 255), 0.45)
        if self.window is not None:
            self.window.present()
            return None
        data = self.pg.image.tobytes(surf, "RGB")
        return np.frombuffer(data, dtype=np.uint8).reshape(self.size[1], self.size[0], 3).copy()

    # ---------------------------------------------------------------- scene
    def _road(self) -> TwoWayRoad:
        assert self.road is not None, "render() sets the road"
        return self.road

    def _top_down(self, world: Any, pose: tuple[float, float, float], overlay: dict[str, Any]) -> None:
        w, h = self.size
        if self._top is None:
            self._top = Renderer(self._road(), "rgb_array", width=w, height=h, scaling=w / 160.0, ego_height=0.55)
        frame = self._top.render(world, pose, overlay)
        assert frame is not None
        self.surface.blit(self.pg.image.frombuffer(frame.tobytes(), (w, h), "RGB"), (0, 0))

    def _perspective(self, world: Any, pose: tuple[float, float, float], visibility: float) -> None:
        pg, surf, cam = self.pg, self.surface, self.camera
        assert cam is not None
        size = self.size
        w, h = size
        rows, k_rows = self._rows(visibility)
        if self._background is None or self._background[0] != visibility:   # sky and ground: drawn once per fog
            self._background = (visibility, pg.Surface(size))
            horizon = int(cam.horizon(size))
            self._background[1].fill(_blend(SKY, float(fog_factor(DRAW_DISTANCE, visibility))),
                                     (0, 0, w, max(0, horizon + 1)))
            self._scanlines(rows, k_rows, [(np.zeros(len(rows)), np.full(len(rows), float(w)), COLORS["grass"])],
                            self._background[1])
        surf.blit(self._background[1], (0, 0))
        cpose = cam.place(pose)
        road = self._road()
        lw, sw = road.lane_width, road.config.shoulder_width
        s_cam = float(world.ego.s) - cam.back
        # the edges of the road bands as screen polylines (geometric spacing: 0.8 m near, ~25 m at 600 m)
        dist = np.concatenate([[0.8], 0.8 * 1.045 ** np.arange(1, 200)])
        ss = s_cam + dist[dist < DRAW_DISTANCE]
        bands = [(-0.5 * lw - sw, 1.5 * lw + sw, COLORS["shoulder"]), (-0.5 * lw, 1.5 * lw, COLORS["asphalt"])]
        bands += [(x - 0.075, x + 0.075, (245, 245, 245))
                  for x in [-0.5 * lw, 1.5 * lw] + ([-0.5 * lw - sw, 1.5 * lw + sw] if sw > 0.0 else [])]
        offsets = sorted({b for band in bands for b in band[:2]})
        xy, depth = self._road_points(cpose, ss, offsets)
        ok = depth.min(axis=0) >= 0.3
        v = xy[0, ok, 1]                       # rows of the road points (all offsets share them on flat ground)
        if v.size >= 2:
            sel = (rows >= float(v.min())) & (rows <= float(v.max()))
            r = rows[sel]
            edge = {l: np.interp(r, xy[j, ok, 1][::-1], xy[j, ok, 0][::-1]) for j, l in enumerate(offsets)}
            self._scanlines(r, k_rows[sel], [(edge[lo], edge[hi], color) for lo, hi, color in bands])
        self._dashes(cpose, s_cam, visibility)
        self._vehicles(world, pose, cpose, visibility)
        if self.view == "first-person":  # the bonnet
            pg.draw.polygon(surf, (30, 90, 20), [(0, h), (int(0.15 * w), int(0.8 * h)),
                                                  (int(0.85 * w), int(0.8 * h)), (w, h)])

    def _rows(self, visibility: float) -> tuple[np.ndarray, np.ndarray]:
        """The screen rows below the horizon and their fog shares: flat ground seen at the angle β below the
        horizontal lies at the forward distance h/tan β."""
        cam = self.camera
        assert cam is not None
        w, h = self.size
        focal = 0.5 * w / math.tan(0.5 * cam.fov)
        top = max(0, int(math.floor(cam.horizon(self.size))) + 1)
        rows = np.arange(top, h, dtype=float)
        beta = np.arctan((rows + 0.5 - 0.5 * h) / focal) + cam.pitch
        dist = np.where(beta > 0.0, cam.height / np.tan(np.maximum(beta, 1e-6)), 1e6)
        return rows, np.asarray(fog_factor(np.minimum(dist, 1e6), visibility))

    def _scanlines(self, rows: np.ndarray, k: np.ndarray,
                   bands: Sequence[tuple[np.ndarray, np.ndarray, tuple[int, int, int]]], target: Any = None) -> None:
        """Fill, row by row, each band between its left and right screen x (in order), fogged by k per row."""
        w = self.size[0]
        fill = (target if target is not None else self.surface).fill
        fog = np.array(FOG_RGB, dtype=float)
        for lo, hi, color in bands:
            c = np.array(color, dtype=float)
            colors = np.rint(c + (fog - c) * k[:, None]).astype(int).tolist()
            x0 = np.clip(np.minimum(lo, hi), 0, w).astype(int).tolist()
            x1 = np.clip(np.maximum(lo, hi) + 1, 0, w).astype(int).tolist()
            for row, a, b, col in zip(rows.astype(int).tolist(), x0, x1, colors, strict=True):
                if b > a:
                    fill(col, (a, row, b - a, 1))

    def _road_points(self, cpose: tuple[float, float, float], ss: np.ndarray, offsets: Sequence[float],
                     z: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Road points (s, l) for every l in ``offsets`` and s in ``ss`` on the screen: (L, S, 2) [px] and
        depths (L, S) [m]; the centre line is evaluated once per s, the offsets along its normal (exact on
        lines and arcs)."""
        road = self._road()
        centre = np.array([road.to_world(float(s), 0.0) for s in ss])
        nx, ny = -np.sin(centre[:, 2]), np.cos(centre[:, 2])
        ls = np.asarray(offsets, dtype=float)[:, None]
        xyz = np.stack([centre[:, 0] + ls * nx, centre[:, 1] + ls * ny, np.full((len(ls), len(ss)), z)], axis=2)
        xy, depth = self.camera.project(cpose, xyz.reshape(-1, 3), self.size)  # type: ignore[union-attr]
        return xy.reshape(len(ls), len(ss), 2), depth.reshape(len(ls), len(ss))

    def _dashes(self, cpose: tuple[float, float, float], s_cam: float, visibility: float) -> None:
        """The dashed centre line: 3 m stripes every 4.33 m (as the top-down view), up to 250 m."""
        cam, road = self.camera, self._road()
        assert cam is not None
        l0 = 0.5 * road.lane_width
        spacing, stripe = 4.33, 3.0
        s0 = math.floor((s_cam + 1.0) / spacing) * spacing + spacing
        starts = np.arange(s0, s_cam + 250.0, spacing)
        if not len(starts):
            return
        ss = np.concatenate([starts, starts + stripe])
        xy, depth = self._road_points(cpose, ss, (l0 - 0.06, l0 + 0.06), z=0.01)
        n = len(starts)
        for i in range(n - 1, -1, -1):
            idx = ((0, i), (0, n + i), (1, n + i), (1, i))
            if min(depth[a, b] for a, b in idx) < 0.3:
                continue
            color = _blend((245, 245, 245), float(fog_factor(starts[i] - s_cam, visibility)))
            self.pg.draw.polygon(self.surface, color, [(float(xy[a, b, 0]), float(xy[a, b, 1])) for a, b in idx])

    def _vehicles(self, world: Any, pose: tuple[float, float, float], cpose: tuple[float, float, float],
                  visibility: float) -> None:
        cam = self.camera
        assert cam is not None
        boxes = []
        for u in world.users:
            x, y, hd = self._road().to_world(u.s, u.l)
            hd += math.atan2(u.vl, u.direction * u.speed) if u.speed > 0.0 else (0.0 if u.direction > 0 else math.pi)
            color = COLORS.get(u.kind, COLORS["car"])
            boxes.append((x, y, hd, u.length, u.width, _HEIGHTS.get(u.kind, 1.5), color))
        if self.view == "chase":
            color = COLORS["crashed"] if getattr(world, "crashed", False) else COLORS["ego"]
            boxes.append((pose[0], pose[1], pose[2], 4.6, 1.85, _HEIGHTS["ego"], color))
        cx, cy, _ = cpose
        boxes.sort(key=lambda b: -math.hypot(b[0] - cx, b[1] - cy))
        for box in boxes:
            self._box(cpose, box, visibility)

    def _box(self, cpose: tuple[float, float, float], box: tuple[Any, ...], visibility: float) -> None:
        """A road user as a shaded box: the faces that face the camera, far ones first."""
        x, y, hd, length, width, height, color = box
        c, s = math.cos(hd), math.sin(hd)
        corners = []
        for dz in (0.0, height):
            for a, b in ((1, 1), (1, -1), (-1, -1), (-1, 1)):
                corners.append((x + 0.5 * length * a * c - 0.5 * width * b * s,
                                y + 0.5 * length * a * s + 0.5 * width * b * c, dz))
        xyz = np.array(corners)
        xy, depth = self.camera.project(cpose, xyz, self.size)  # type: ignore[union-attr]
        if depth.min() < 0.5:
            return
        dist = math.hypot(x - cpose[0], y - cpose[1])
        k = float(fog_factor(dist, visibility))
        cam_xyz = np.array([cpose[0], cpose[1], self.camera.height])  # type: ignore[union-attr]
        faces = [((4, 5, 6, 7), 1.0), ((0, 1, 5, 4), 0.8), ((3, 2, 6, 7), 0.65), ((1, 2, 6, 5), 0.75),
                 ((0, 3, 7, 4), 0.75)]
        centre = xyz.mean(axis=0)
        drawn = []
        for idx, shade in faces:
            fc = xyz[list(idx)].mean(axis=0)
            normal = fc - centre
            if float(np.dot(normal, cam_xyz - fc)) > 0.0:
                drawn.append((float(np.linalg.norm(cam_xyz - fc)), idx, shade))
        for _, idx, shade in sorted(drawn, reverse=True):
            col = _blend(tuple(int(v * shade) for v in color), k)
            self.pg.draw.polygon(self.surface, col, [(float(xy[i][0]), float(xy[i][1])) for i in idx])

    # ---------------------------------------------------------------- overlays
    def _text(self, text: str, pos: tuple[int, int], font: str = "small",
              color: tuple[int, int, int] = (240, 240, 240), center: bool = False) -> None:
        img = self._fonts[font].render(text, True, color)
        x, y = pos
        if center:
            x -= img.get_width() // 2
        self.surface.blit(img, (x, y))

    def _dashboard(self, o: Mapping[str, Any]) -> None:
        """Speed, the wheel torque (motor and driver, ±λ marks), authority, mode and time at the bottom."""
        pg, surf = self.pg, self.surface
        w, h = self.size
        ph = 78
        panel = pg.Surface((w, ph), pg.SRCALPHA)
        panel.fill((*COLORS["panel"], 200))
        surf.blit(panel, (0, h - ph))
        speed = o.get("speed")
        self._text(f"{float(speed) * 3.6:5.1f}" if speed is not None else "  -", (20, h - ph + 10), "big")
        self._text("km/h", (130, h - ph + 22))
        bar_x, bar_w = 420, max(100, w - 700)
        mid = bar_x + bar_w // 2
        scale = 12.0
        lam = o.get("authority")
        for j, (label, key, color) in enumerate((("wheel torque (motor)", "torque_motor", COLORS["car"]),
                                                  ("driver torque", "torque_driver", COLORS["sensor"]))):
            y = h - ph + 12 + 30 * j
            v = o.get(key)
            value = float(v) if v is not None else float("nan")
            self._text(f"{label} {value:+5.1f} N·m" if math.isfinite(value) else f"{label}   -",
                       (bar_x - 215, y))
            pg.draw.line(surf, (200, 200, 200), (mid, y - 2), (mid, y + 16), 1)
            if lam is not None and math.isfinite(float(lam)):
                off = int(min(float(lam), scale) / scale * bar_w / 2)
                for sx in (mid - off, mid + off):
                    pg.draw.line(surf, COLORS["crashed"], (sx, y - 2), (sx, y + 16), 2)
            if math.isfinite(value):  # + is a torque to the left: drawn to the left
                n = int(max(-1.0, min(1.0, value / scale)) * bar_w / 2)
                pg.draw.rect(surf, color, (mid - n, y + 3, n, 10) if n >= 0 else (mid, y + 3, -n, 10))
        lam_txt = f"{float(lam):.1f} N·m" if lam is not None and math.isfinite(float(lam)) else "-"
        self._text(f"authority lambda {lam_txt}", (bar_x + bar_w + 20, h - ph + 12))
        t = o.get("t")
        self._text(f"mode {o.get('mode', '-')}   t {float(t):.1f} s" if t is not None else "", (bar_x + bar_w + 20,
                                                                                            h - ph + 42))

    def _legend(self) -> None:
        w = self.size[0]
        for i, line in enumerate(KEY_LEGEND):
            self._text(line, (w - 260, 10 + 20 * i), color=(20, 20, 20))

    def _banner(self, text: str, color: tuple[int, int, int], at: float) -> None:
        pg = self.pg
        w, h = self.size
        img = self._fonts["big"].render(text, True, color)
        box = pg.Surface((img.get_width() + 40, img.get_height() + 20), pg.SRCALPHA)
        box.fill((0, 0, 0, 170))
        x, y = (w - box.get_width()) // 2, int(at * h)
        self.surface.blit(box, (x, y))
        self.surface.blit(img, (x + 20, y + 10))

    def close(self) -> None:
        if self._top is not None:
            self._top.close()
            self._top = None
