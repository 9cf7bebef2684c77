"""The camera's wired remote release, switched through an optocoupler (hardware/wiring.md).

For a camera whose USB interface offers no remote release, a burst holds the shutter button
down by shorting the remote socket's shutter and focus lines to its common (the EOS 1200D's
E3 2.5 mm jack) through a PC817's transistor, whose LED this GPIO drives. The output starts low
(`initial_value=False`: released) and is released again on close, so the camera is never left
shooting; the boot-time pull-down of BCM 9-27 keeps it released while the Pi starts.
"""

from __future__ import annotations

from gpiozero import OutputDevice
from gpiozero.pins import Factory


class WiredRelease:
    """Press and let go of the camera's shutter through the remote socket."""

    def __init__(self, pin: int, *, pin_factory: Factory | None = None) -> None:
        self._device = OutputDevice(pin, initial_value=False, pin_factory=pin_factory)

    @property
    def pressed(self) -> bool:
        return bool(self._device.value)

    def press(self) -> None:
        self._device.on()

    def let_go(self) -> None:
        self._device.off()

    def close(self) -> None:
        self.let_go()
        self._device.close()
