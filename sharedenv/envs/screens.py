"""Full-window screens for participant sessions: messages (instructions, breaks), rating forms (questionnaires
answered in the window) and the end-of-episode KPI screen.

Input is keyboard or gamepad, read from pygame events (``event_source``: default ``pygame.event.get``; tests
post events):

- messages: ENTER / SPACE or gamepad button 0 (A) continues (after ``min_duration`` seconds: a break counts
  down), ESC stops the session (returns None);
- rating forms: UP / DOWN (W / S, the hat or stick y) select an item, LEFT / RIGHT (A / D, the hat or stick x)
  move the mark, the digit keys 1-9 set it directly, ENTER / button 0 confirms once every item is rated,
  ESC stops. Items start unrated, so nothing is recorded that the participant did not choose.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Sequence
from typing import Any

__all__ = ["RatingItem", "Screens", "wrap"]

RatingItem = tuple[str, str, str]
"""(prompt, left anchor, right anchor) of one rating item."""


def wrap(text: str, width: int) -> list[str]:
    """Greedy word wrap to at most ``width`` characters per line (paragraphs kept)."""
    lines: list[str] = []
    for para in text.split("\n"):
        line = ""
        for word in para.split():
            if line and len(line) + 1 + len(word) > width:
                lines.append(line)
                line = word
            else:
                line = f"{line} {word}" if line else word
        lines.append(line)
    return lines


class Screens:
    """Screens drawn on a pygame surface (a :class:`sharedenv.envs.view.Window`'s canvas, or any surface).

    Args:
        surface: where to draw (size = the logical frame size).
        present: called after every drawn frame (e.g. ``Window.present``; default ``pygame.display.flip``
            when a display is set, else nothing).
        event_source: returns the pending pygame events.
        clock: wall clock [s] (for minimum durations).
        frame_period: idle time between two frames while waiting for input [s].
    """

    def __init__(self, surface: Any, present: Callable[[], None] | None = None,
                 event_source: Callable[[], Iterable[Any]] | None = None,
                 clock: Callable[[], float] = time.monotonic, frame_period: float = 1.0 / 30.0) -> None:
        import pygame

        pygame.font.init()
        self.pg = pygame
        self.surface = surface
        self._present = present
        self._events = event_source or pygame.event.get
        self._clock = clock
        self.frame_period = frame_period
        self._fonts = {k: pygame.font.Font(None, px) for k, px in (("small", 24), ("text", 32), ("title", 52))}

    # ---------------------------------------------------------------- basics
    def _show(self) -> None:
        if self._present is not None:
            self._present()
        elif self.pg.display.get_init() and self.pg.display.get_surface() is self.surface:
            self.pg.display.flip()

    def _idle(self) -> None:
        if self.frame_period > 0:
            time.sleep(self.frame_period)

    def _text(self, text: str, pos: tuple[int, int], font: str = "text", color: tuple[int, int, int] = (235, 235, 235),
              center: bool = False) -> int:
        img = self._fonts[font].render(text, True, color)
        x = pos[0] - img.get_width() // 2 if center else pos[0]
        self.surface.blit(img, (x, pos[1]))
        return int(img.get_height())

    def _page(self, title: str, lines: Sequence[str], footer: str) -> None:
        w, h = self.surface.get_size()
        self.surface.fill((24, 26, 32))
        self._text(title, (w // 2, int(0.08 * h)), "title", center=True)
        y = int(0.2 * h)
        for line in lines:
            y += self._text(line, (int(0.1 * w), y)) + 6
        self._text(footer, (w // 2, int(0.9 * h)), "small", (180, 180, 190), center=True)

    def _kind(self, event: Any) -> str | None:
        """An input event as one of quit, confirm, up, down, left, right, digitN (or None)."""
        pg = self.pg
        if event.type == pg.QUIT:
            return "quit"
        if event.type == pg.KEYDOWN:
            keys = {pg.K_ESCAPE: "quit", pg.K_RETURN: "confirm", pg.K_KP_ENTER: "confirm", pg.K_SPACE: "confirm",
                    pg.K_UP: "up", pg.K_w: "up", pg.K_DOWN: "down", pg.K_s: "down", pg.K_LEFT: "left",
                    pg.K_a: "left", pg.K_RIGHT: "right", pg.K_d: "right"}
            if event.key in keys:
                return keys[event.key]
            for n in range(1, 10):
                if event.key in (getattr(pg, f"K_{n}"), getattr(pg, f"K_KP{n}")):
                    return f"digit{n}"
            return None
        if event.type == pg.JOYBUTTONDOWN:
            return "confirm" if event.button == 0 else None
        if event.type == pg.JOYHATMOTION:
            x, y = event.value
            return "left" if x < 0 else "right" if x > 0 else "up" if y > 0 else "down" if y < 0 else None
        if event.type == pg.JOYAXISMOTION and abs(event.value) > 0.6 and event.axis in (0, 1):
            if event.axis == 0:
                return "left" if event.value < 0 else "right"
            return "up" if event.value < 0 else "down"
        return None

    # ---------------------------------------------------------------- screens
    def message(self, title: str, text: str, min_duration: float = 0.0, timeout: float | None = None
                ) -> bool | None:
        """Show a message until confirmed (not before ``min_duration`` seconds) or ``timeout`` seconds have
        passed; True, or None on ESC."""
        start = self._clock()
        lines = wrap(text, 60)
        while True:
            elapsed = self._clock() - start
            if timeout is not None and elapsed >= timeout:
                return True
            left = min_duration - elapsed
            footer = (f"please wait {math.ceil(left):d} s" if left > 0 else
                      "ENTER or button A: continue      ESC: stop the session (it can be resumed)")
            self._page(title, lines, footer)
            self._show()
            for event in self._events():
                kind = self._kind(event)
                if kind == "quit":
                    return None
                if kind == "confirm" and left <= 0:
                    return True
            self._idle()

    def rating(self, title: str, items: Sequence[RatingItem], points: int,
               intro: str = "") -> tuple[int, ...] | None:
        """A rating form: each item gets a box 1..points; the answers, or None on ESC."""
        if not 2 <= points <= 9:
            raise ValueError(f"points = {points}; allowed 2..9")
        answers: list[int | None] = [None] * len(items)
        current = 0
        while True:
            self._draw_form(title, items, points, answers, current, intro)
            self._show()
            for event in self._events():
                kind = self._kind(event)
                if kind == "quit":
                    return None
                if kind == "up":
                    current = max(0, current - 1)
                elif kind == "down":
                    current = min(len(items) - 1, current + 1)
                elif kind in ("left", "right"):
                    a = answers[current]
                    step = -1 if kind == "left" else 1
                    answers[current] = (points + 1) // 2 if a is None else min(points, max(1, a + step))
                elif kind is not None and kind.startswith("digit") and int(kind[5:]) <= points:
                    answers[current] = int(kind[5:])
                    current = min(len(items) - 1, current + 1)
                elif kind == "confirm":
                    if all(a is not None for a in answers):
                        return tuple(int(a) for a in answers)  # type: ignore[arg-type]
                    current = next(i for i, a in enumerate(answers) if a is None)
            self._idle()

    def _draw_form(self, title: str, items: Sequence[RatingItem], points: int, answers: Sequence[int | None],
                   current: int, intro: str) -> None:
        pg = self.pg
        w, h = self.surface.get_size()
        self.surface.fill((24, 26, 32))
        self._text(title, (w // 2, int(0.04 * h)), "title", center=True)
        y = int(0.12 * h)
        for line in wrap(intro, 80):
            y += self._text(line, (int(0.06 * w), y), "small") + 2
        row_h = max(28, int((0.78 * h - y) / max(1, len(items))))
        box = min(30, row_h - 8)
        gap = box + 10
        boxes_w = points * gap
        x_boxes = (w - boxes_w) // 2
        for i, (prompt, left, right) in enumerate(items):
            yy = y + 8 + i * row_h
            if i == current:
                pg.draw.rect(self.surface, (60, 64, 80), (int(0.02 * w), yy - 4, int(0.96 * w), row_h - 2))
            if prompt:
                self._text(prompt, (int(0.03 * w), yy), "small", (200, 200, 120))
            self._text(left, (x_boxes - 12 - self._fonts["small"].size(left)[0], yy + box // 4), "small")
            self._text(right, (x_boxes + boxes_w + 4, yy + box // 4), "small")
            for k in range(points):
                rect = (x_boxes + k * gap, yy, box, box)
                chosen = answers[i] == k + 1
                pg.draw.rect(self.surface, (90, 200, 90) if chosen else (200, 200, 200), rect, 0 if chosen else 2)
        missing = sum(a is None for a in answers)
        footer = ("UP/DOWN: item   LEFT/RIGHT or 1-9: box   ENTER: confirm" +
                  (f"   ({missing} item(s) not rated yet)" if missing else "   (all rated: ENTER to confirm)"))
        self._text(footer, (w // 2, int(0.93 * h)), "small", (180, 180, 190), center=True)
