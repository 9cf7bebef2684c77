"""Buttons on mock pins: press, hold, debounce, as gpiozero's own timers decide them."""

from __future__ import annotations

import threading
import time

import pytest

from smartflash.rig.buttons import MODE_HOLD, MODE_PRESS, SHUTTER, Buttons

SHUTTER_PIN, MODE_PIN = 5, 6


@pytest.fixture
def buttons(mock_factory):
    events: list[str] = []
    lock = threading.Lock()

    def emit(name: str) -> None:
        with lock:
            events.append(name)

    b = Buttons(SHUTTER_PIN, MODE_PIN, emit, hold_s=0.3, bounce_s=0.02, pin_factory=mock_factory)
    yield b, events, mock_factory
    b.close()


def press(factory, pin: int, seconds: float) -> None:
    factory.pin(pin).drive_low()
    time.sleep(seconds)
    factory.pin(pin).drive_high()
    time.sleep(0.03)


def test_shutter_press_is_one_event(buttons):
    b, events, factory = buttons
    press(factory, SHUTTER_PIN, 0.05)
    assert events == [SHUTTER]


def test_short_mode_press_and_long_hold_are_told_apart(buttons):
    b, events, factory = buttons
    press(factory, MODE_PIN, 0.05)
    assert events == [MODE_PRESS]
    press(factory, MODE_PIN, 0.45)
    assert events == [MODE_PRESS, MODE_HOLD]     # a hold is not also a press on release


def test_a_hold_fires_while_the_button_is_still_down(buttons):
    b, events, factory = buttons
    factory.pin(MODE_PIN).drive_low()
    time.sleep(0.45)
    assert events == [MODE_HOLD]
    factory.pin(MODE_PIN).drive_high()
    time.sleep(0.03)
    assert events == [MODE_HOLD]


def test_contact_bounce_is_ignored(mock_factory):
    now = [100.0]
    events: list[str] = []
    b = Buttons(SHUTTER_PIN, MODE_PIN, events.append, hold_s=0.3, bounce_s=0.02,
                pin_factory=mock_factory, clock=lambda: now[0])
    try:
        pin = mock_factory.pin(SHUTTER_PIN)
        for _ in range(4):              # a bouncing contact: edges 2 ms apart
            pin.drive_low()
            now[0] += 0.002
            pin.drive_high()
            now[0] += 0.002
        time.sleep(0.03)
        assert events == [SHUTTER]
        now[0] += 0.05
        pin.drive_low()
        pin.drive_high()
        time.sleep(0.03)
        assert events == [SHUTTER, SHUTTER]
    finally:
        b.close()
