"""The twin's battery: a Li-ion pack the world drains, and the I2C bus its gauge answers on.

The pack follows the Tremblay-Dessaint discharge model (Tremblay & Dessaint, "Experimental
validation of a battery dynamic model for EV applications", World Electric Vehicle Journal 3,
2009): V = E0 - R i - K Q / (Q - it) (it + i) + A exp(-B it) per cell, with `it` the charge
drawn (Ah) and i the discharge current (A), parameters of a typical 2.5 Ah 18650 cell. It is
not the gauge code's rest-voltage table, so an estimate from the INA219's voltage meets an
independent truth.

`SimI2CBus` has smbus2.SMBus's `read_word_data`/`close` and serves the registers of a MAX17048
(VCELL, SOC, VERSION) or an INA219 (CONFIG, SHUNT, BUS) computed from the pack at that moment,
byte order as on the wire, so the appliance reads it with its ordinary gauge code. Another
address raises the OSError (121, Remote I/O error) that smbus2 raises when nothing answers.
"""

from __future__ import annotations

import errno
import math
import threading
from dataclasses import dataclass, field


@dataclass
class Pack:
    """`cells` Li-ion cells in series; `drawn_ah` charge taken so far; `current_a` the present
    discharge current (A, positive while discharging)."""

    cells: int = 2
    capacity_ah: float = 2.5
    e0_v: float = 3.78
    r_ohm: float = 0.06
    k_v: float = 0.01
    a_v: float = 0.45
    b_per_ah: float = 2.0
    drawn_ah: float = 0.0
    current_a: float = 0.0
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    @property
    def soc(self) -> float:
        """True state of charge, 0..1."""
        return max(0.0, 1.0 - self.drawn_ah / self.capacity_ah)

    def set_percent(self, percent: float) -> None:
        with self._lock:
            self.drawn_ah = self.capacity_ah * (1.0 - percent / 100.0)

    def cell_voltage(self) -> float:
        """Terminal voltage of one cell under the present current."""
        q, it, i = self.capacity_ah, min(self.drawn_ah, 0.999 * self.capacity_ah), self.current_a
        volts = (self.e0_v - self.r_ohm * i - self.k_v * q / (q - it) * (it + i)
                 + self.a_v * math.exp(-self.b_per_ah * it))
        return max(volts, 0.0)          # past the knee the model's voltage goes negative

    def drain(self, power_w: float, seconds: float, efficiency: float = 0.9) -> None:
        """Deliver `power_w` to the 5 V rail for `seconds` through a converter of `efficiency`."""
        with self._lock:
            volts = max(self.cell_voltage() * self.cells, 0.5)
            self.current_a = power_w / (efficiency * volts)
            self.drawn_ah = min(self.capacity_ah, self.drawn_ah + self.current_a * seconds / 3600)


def _wire(word: int) -> int:
    """A big-endian register value as an SMBus word read delivers it (low byte first)."""
    word &= 0xFFFF
    return ((word & 0xFF) << 8) | (word >> 8)


class SimI2CBus:
    """The gauge chip `chip` ("max17048" or "ina219") at `address` on a simulated I2C bus."""

    def __init__(self, pack: Pack, chip: str, address: int, shunt_ohm: float = 0.01) -> None:
        self.pack, self.chip, self.address, self.shunt_ohm = pack, chip, address, shunt_ohm
        self.reads = 0
        self.failing = False          # a loose I2C wire: every read fails

    def read_word_data(self, i2c_addr: int, register: int, force: bool | None = None) -> int:
        if self.failing or i2c_addr != self.address or self.chip == "none":
            raise OSError(errno.EREMOTEIO, "Remote I/O error")
        self.reads += 1
        return _wire(self._register(register))

    def _register(self, register: int) -> int:
        pack = self.pack
        if self.chip == "max17048":
            values = {0x02: round(pack.cell_voltage() / 78.125e-6),
                      0x04: round(pack.soc * 100 * 256), 0x08: 0x0012, 0x0C: 0x971C}
        else:
            shunt = round(-pack.current_a * self.shunt_ohm / 10e-6)    # into the pack
            bus_v = pack.cell_voltage() * pack.cells
            values = {0x00: 0x399F, 0x01: shunt & 0xFFFF,
                      0x02: (round(bus_v / 4e-3) << 3) | 0x2}
        return values.get(register, 0x0000) & 0xFFFF

    def close(self) -> None:
        """Nothing to release (smbus2.SMBus closes its file)."""
