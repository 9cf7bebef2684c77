"""The battery's fuel gauge on I2C (smbus2), from config [battery].

Two chips that common Raspberry Pi UPS boards carry, both read register by register through an
SMBus object (smbus2.SMBus on the Pi; the twin hands in its own bus with the same methods):

- MAX17048 / MAX17043 ModelGauge fuel gauge (Maxim/Analog Devices datasheet 19-6171 and
  19-4667): VCELL at 0x02 (78.125 uV per LSB; the 17043's 12-bit value at 1.25 mV in the upper
  bits is the same number), SOC at 0x04 (1/256 % per LSB), VERSION at 0x08. The chip itself
  estimates the charge.
- INA219 current/voltage monitor (TI datasheet SBOS448): shunt voltage at 0x01 (signed, 10 uV
  per LSB), bus voltage at 0x02 (bits 15..3, 4 mV per LSB; bit 0 = overflow). The charge is
  estimated here from the pack's open-circuit voltage (terminal voltage plus the I x R drop)
  on a typical Li-ion curve, so it is coarser than a ModelGauge's.

Both chips send the most significant byte first, SMBus word reads deliver the least significant
byte first: every word is byte-swapped. Nothing is written to either chip.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from smartflash.core.config import BatteryConfig
from smartflash.core.errors import RigError

CHIPS = ("none", "max17048", "ina219")
# Open-circuit voltage of one Li-ion (NMC/LCO) cell at rest against its state of charge:
# typical values read off manufacturers' discharge curves at C/20 (e.g. Samsung INR18650-25R).
OCV_V = (3.00, 3.30, 3.50, 3.60, 3.68, 3.73, 3.77, 3.80, 3.84, 3.90, 3.97, 4.06, 4.20)
OCV_PERCENT = (0, 2, 5, 10, 20, 30, 40, 50, 60, 70, 80, 90, 100)


class BatteryError(RigError, RuntimeError):
    """The gauge cannot be opened or read (no bus, nothing at the address, a wrong chip)."""


class SMBusLike(Protocol):
    """The part of smbus2.SMBus the gauges use."""

    def read_word_data(self, i2c_addr: int, register: int) -> int: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class BatteryReading:
    """Charge (%), pack voltage (V) and, where the chip measures it, the current into the
    pack (A; negative while discharging)."""

    percent: float
    voltage_v: float
    current_a: float | None = None


def _word(bus: SMBusLike, address: int, register: int) -> int:
    raw = bus.read_word_data(address, register)
    return ((raw & 0xFF) << 8) | ((raw >> 8) & 0xFF)


def percent_from_ocv(cell_v: float) -> float:
    """State of charge (%) of one cell from its open-circuit voltage (OCV_V curve)."""
    return float(np.interp(cell_v, OCV_V, OCV_PERCENT))


class Max17048:
    """MAX17048/MAX17043 at `address` (0x36), the gauge of a pack of `cells` in series."""

    def __init__(self, bus: SMBusLike, address: int = 0x36, cells: int = 1) -> None:
        self.bus, self.address, self.cells = bus, address, cells

    def probe(self) -> None:
        """Refuse a bus where no MAX1704x answers (VERSION 0x0000 or 0xFFFF)."""
        version = _word(self.bus, self.address, 0x08)
        if version in (0x0000, 0xFFFF):
            raise BatteryError(f"no MAX1704x at {self.address:#04x} (VERSION {version:#06x})")

    def read(self) -> BatteryReading:
        vcell = _word(self.bus, self.address, 0x02) * 78.125e-6
        soc = _word(self.bus, self.address, 0x04) / 256.0
        return BatteryReading(percent=min(soc, 100.0), voltage_v=vcell * self.cells)


class Ina219:
    """INA219 at `address` (0x40-0x4F; 0x42 on Waveshare's UPS HAT (B)) on the pack's
    positive lead through a `shunt_ohm` shunt; `cells` in series of `internal_ohm` each."""

    def __init__(self, bus: SMBusLike, address: int = 0x42, cells: int = 2,
                 shunt_ohm: float = 0.01, internal_ohm: float = 0.06) -> None:
        self.bus, self.address, self.cells = bus, address, cells
        self.shunt_ohm, self.internal_ohm = shunt_ohm, internal_ohm

    def probe(self) -> None:
        """Refuse a bus where the configuration register reads as nothing (0x0000/0xFFFF)."""
        config = _word(self.bus, self.address, 0x00)
        if config in (0x0000, 0xFFFF):
            raise BatteryError(f"no INA219 at {self.address:#04x} (CONFIG {config:#06x})")

    def read(self) -> BatteryReading:
        shunt = _word(self.bus, self.address, 0x01)
        shunt_v = (shunt - 0x10000 if shunt & 0x8000 else shunt) * 10e-6
        bus_word = _word(self.bus, self.address, 0x02)
        if bus_word & 0x1:
            raise BatteryError(f"INA219 at {self.address:#04x}: math overflow (shunt range)")
        volts = (bus_word >> 3) * 4e-3
        current = shunt_v / self.shunt_ohm
        cell_ocv = (volts - current * self.internal_ohm * self.cells) / self.cells
        return BatteryReading(percent=percent_from_ocv(cell_ocv), voltage_v=volts,
                              current_a=current)


Gauge = Max17048 | Ina219


def build_gauge(config: BatteryConfig, bus: SMBusLike | None = None) -> Gauge | None:
    """The configured gauge (None for chip "none"), probed; `bus` replaces /dev/i2c-<port>."""
    if config.chip == "none":
        return None
    if config.chip not in CHIPS:
        raise BatteryError(f"unknown battery chip {config.chip!r}; use one of {CHIPS}")
    try:
        if bus is None:
            from smbus2 import SMBus

            bus = SMBus(config.i2c_port)
        gauge: Gauge
        if config.chip == "max17048":
            gauge = Max17048(bus, config.i2c_address, config.cells)
        else:
            gauge = Ina219(bus, config.i2c_address, config.cells, config.shunt_ohm,
                           config.internal_ohm)
        gauge.probe()
    except OSError as err:
        raise BatteryError(f"battery gauge {config.chip} on /dev/i2c-{config.i2c_port} "
                           f"address {config.i2c_address:#04x}: {err}") from err
    return gauge

