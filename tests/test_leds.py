"""LED ring safety invariants, read back from MockFactory pin histories."""

from __future__ import annotations

import threading
import time

import pytest
from ledcheck import all_low, histories, max_simultaneous_on, on_intervals

from smartflash.rig.leds import LedRing, LedSafetyError, LedWatchdogError

PINS = [27, 17, 22, 23, 4, 14, 15, 18]


@pytest.fixture
def ring(mock_factory):
    ring = LedRing(PINS, pin_factory=mock_factory, max_on_s=0.3)
    ring.arm()
    yield ring
    ring.close()


def test_pins_start_low_as_outputs(ring, mock_factory):
    for pin in PINS:
        mock_pin = mock_factory.pin(pin)
        assert mock_pin.function == "output"
        assert mock_pin.state is False or mock_pin.state == 0
        assert all(not state for _, state in histories(mock_factory, [pin])[pin])


def test_exposure_turns_exactly_one_led_on_then_off(ring, mock_factory):
    with ring.exposure(2):
        assert ring.states() == [i == 2 for i in range(8)]
        assert mock_factory.pin(22).state
    assert all_low(mock_factory, PINS)
    states = [state for _, state in histories(mock_factory, [22])[22]]
    assert states == [False, True, False]
    for pin in set(PINS) - {22}:
        assert not any(state for _, state in histories(mock_factory, [pin])[pin])


def test_exception_inside_exposure_leaves_led_off(ring, mock_factory):
    with pytest.raises(ZeroDivisionError), ring.exposure(0):
        _ = 1 / 0
    assert all_low(mock_factory, PINS)
    assert on_intervals(mock_factory, 27) and on_intervals(mock_factory, 27)[0] < 0.1


def test_keyboard_interrupt_inside_exposure_leaves_led_off(ring, mock_factory):
    with pytest.raises(KeyboardInterrupt), ring.exposure(5):
        raise KeyboardInterrupt
    assert all_low(mock_factory, PINS)


def test_unarmed_ring_refuses_exposure(mock_factory):
    ring = LedRing(PINS, pin_factory=mock_factory)
    try:
        with pytest.raises(LedSafetyError, match="only be switched on while"), ring.exposure(0):
            pass
        assert max_simultaneous_on(mock_factory, PINS) == 0
    finally:
        ring.close()


def test_disarm_forces_all_low(ring, mock_factory):
    with ring.exposure(1):
        ring.disarm()
        assert all_low(mock_factory, PINS)
    with pytest.raises(LedSafetyError), ring.exposure(1):
        pass


def test_second_led_refused_while_one_is_on(ring, mock_factory):
    with ring.exposure(0):
        with pytest.raises(LedSafetyError, match="already on"), ring.exposure(1):
            pass
        assert ring.states() == [True] + [False] * 7
    assert max_simultaneous_on(mock_factory, PINS) == 1


def test_config_may_allow_two_at_once(mock_factory):
    ring = LedRing(PINS, pin_factory=mock_factory, max_simultaneous=2)
    ring.arm()
    try:
        with ring.exposure(0), ring.exposure(4):
            assert sum(ring.states()) == 2
            with pytest.raises(LedSafetyError), ring.exposure(5):
                pass
    finally:
        ring.close()
    assert max_simultaneous_on(mock_factory, PINS) == 2


def test_watchdog_forces_off_a_hanging_exposure(ring, mock_factory):
    with pytest.raises(LedWatchdogError, match="LED 3 was on for more than 0.3 s"):
        with ring.exposure(3):
            time.sleep(0.8)  # a camera that hangs with the LED on
    (interval,) = on_intervals(mock_factory, 23)
    assert 0.3 <= interval < 0.3 + 0.1
    assert ring.fault is not None
    with pytest.raises(LedWatchdogError), ring.exposure(3):
        pass
    ring.clear_fault()
    with ring.exposure(3):
        pass
    assert all_low(mock_factory, PINS)


def test_watchdog_runs_independently_of_a_blocked_caller(ring, mock_factory):
    """The watchdog fires even when the thread holding the exposure never returns."""
    release = threading.Event()

    def hang() -> None:
        try:
            with ring.exposure(6):
                release.wait(5)
        except LedWatchdogError:
            pass

    worker = threading.Thread(target=hang)
    worker.start()
    time.sleep(0.6)
    assert all_low(mock_factory, PINS)   # still inside the exposure, yet off
    release.set()
    worker.join()


def test_watchdog_drops_a_pin_driven_behind_its_back(ring, mock_factory):
    ring._leds[7].on()   # simulates a stray write outside exposure()
    time.sleep(0.1)
    assert all_low(mock_factory, PINS)


def test_all_off_is_idempotent_and_thread_safe(ring, mock_factory):
    with ring.exposure(4):
        threads = [threading.Thread(target=ring.all_off) for _ in range(8)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        assert all_low(mock_factory, PINS)
    ring.all_off()
    assert all_low(mock_factory, PINS)


def test_close_leaves_pins_low(mock_factory):
    ring = LedRing(PINS, pin_factory=mock_factory)
    ring.arm()
    with ring.exposure(0):
        ring.close()
    assert all_low(mock_factory, PINS)
    with pytest.raises(LedSafetyError, match="closed"), ring.exposure(0):
        pass


def test_disarm_racing_an_exposure_never_leaves_the_led_on(mock_factory):
    """disarm() from another thread while exposures start: no LED stays on once disarmed."""
    ring = LedRing(PINS, pin_factory=mock_factory, max_on_s=1.0)
    try:
        for _ in range(50):
            ring.arm()
            racer = threading.Thread(target=ring.disarm)
            racer.start()
            try:
                with ring.exposure(0):
                    racer.join()
                    assert not ring.armed
                    assert all_low(mock_factory, PINS)   # disarmed: off, even mid-exposure
            except LedSafetyError:
                racer.join()
            assert all_low(mock_factory, PINS)
        assert max_simultaneous_on(mock_factory, PINS) <= 1
    finally:
        ring.close()
