"""Participant screens with injected key / joystick events: messages, breaks, rating forms."""

import os

os.environ["SDL_VIDEODRIVER"] = "offscreen"

import pygame  # noqa: E402
import pytest  # noqa: E402

from sharedenv.envs.screens import Screens, wrap  # noqa: E402


def _script(events):
    """An event source that hands out one scripted event per frame."""
    queue = list(events)
    return lambda: [queue.pop(0)] if queue else []


def key(k):
    return pygame.event.Event(pygame.KEYDOWN, key=k, mod=0, unicode="", scancode=0)


def _screens(events, clock=None):
    pygame.font.init()
    kwargs = {"clock": clock} if clock else {}
    return Screens(pygame.Surface((480, 270)), event_source=_script(events), frame_period=0.0, **kwargs)


def test_message_confirms_stops_and_honours_the_minimum_duration() -> None:
    assert _screens([key(pygame.K_RETURN)]).message("t", "hello") is True
    assert _screens([key(pygame.K_ESCAPE)]).message("t", "hello") is None
    assert _screens([pygame.event.Event(pygame.JOYBUTTONDOWN, button=0, joy=0, instance_id=0)]).message("t", "x")
    t = iter(range(100))
    # the clock ticks 1 s per frame from 0: ENTER at 1 s and 2 s is ignored in a 3 s break, the one at 3 s counts
    s = _screens([key(pygame.K_RETURN)] * 4, clock=lambda: float(next(t)))
    assert s.message("Break", "rest", min_duration=3.0) is True
    assert next(t) == 4
    assert _screens([]).message("t", "x", timeout=0.0) is True


def test_rating_form_with_digits_arrows_and_a_gamepad() -> None:
    digits = [key(getattr(pygame, f"K_{n}")) for n in (2, 1, 4, 2, 1, 5, 2, 4, 3)]
    assert _screens(digits + [key(pygame.K_RETURN)]).rating("VdL", [("", "a", "b")] * 9, 5) == (2, 1, 4, 2, 1, 5,
                                                                                                 2, 4, 3)
    # arrows: RIGHT marks the middle box first, then moves; ENTER with an unrated item jumps to it
    events = [key(pygame.K_RIGHT), key(pygame.K_RIGHT), key(pygame.K_RETURN), key(pygame.K_LEFT),
              key(pygame.K_LEFT), key(pygame.K_LEFT), key(pygame.K_RETURN)]
    assert _screens(events).rating("x", [("", "a", "b")] * 2, 9) == (6, 3)
    hat = [pygame.event.Event(pygame.JOYHATMOTION, value=v, hat=0, joy=0, instance_id=0)
           for v in ((1, 0), (0, -1), (-1, 0), (-1, 0))]
    ok = pygame.event.Event(pygame.JOYBUTTONDOWN, button=0, joy=0, instance_id=0)
    assert _screens(hat + [ok]).rating("x", [("", "a", "b")] * 2, 5) == (3, 2)
    assert _screens([key(pygame.K_9), key(pygame.K_ESCAPE)]).rating("x", [("", "a", "b")], 5) is None
    with pytest.raises(ValueError):
        _screens([]).rating("x", [("", "a", "b")], 12)


def test_wrap() -> None:
    assert wrap("one two three four", 9) == ["one two", "three", "four"]
    assert wrap("a\nb", 10) == ["a", "b"]
