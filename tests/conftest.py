"""Shared fixtures: a fresh gpiozero MockFactory per test, with pin changes time-stamped."""

from __future__ import annotations

import pytest
from gpiozero import Device
from gpiozero.pins.mock import MockFactory
from ledcheck import RecordingMockPin


@pytest.fixture
def mock_factory():
    """A MockFactory of RecordingMockPins, reset after the test so pins can be reclaimed."""
    RecordingMockPin.log.clear()
    factory = MockFactory(pin_class=RecordingMockPin)
    previous = Device.pin_factory
    Device.pin_factory = factory
    yield factory
    factory.reset()
    Device.pin_factory = previous
