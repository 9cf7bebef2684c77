"""The fuel-gauge code path (rig.battery) against datasheet register values and against the
twin's pack (sim.battery) read through its simulated I2C bus."""

from __future__ import annotations

import pytest

from smartflash.core.config import ConfigError, load_config
from smartflash.rig.battery import BatteryError, Ina219, Max17048, build_gauge
from smartflash.sim.battery import Pack, SimI2CBus


class WordBus:
    """Answers fixed words as an SMBus read delivers them (least significant byte first)."""

    def __init__(self, words: dict[int, int]) -> None:
        self.words = words

    def read_word_data(self, address: int, register: int) -> int:
        return self.words[register]

    def close(self) -> None: ...


def test_max17048_registers_decode_as_the_datasheet_says():
    # VCELL 0xB900 = 47360 x 78.125 uV = 3.700 V; SOC 0x5A80 = 90 + 128/256 %; sent LSB first
    gauge = Max17048(WordBus({0x02: 0x00B9, 0x04: 0x805A, 0x08: 0x1200}), cells=1)
    gauge.probe()
    reading = gauge.read()
    assert reading.voltage_v == pytest.approx(3.700, abs=1e-9)
    assert reading.percent == pytest.approx(90.5)
    assert reading.current_a is None


def test_ina219_registers_decode_as_the_datasheet_says():
    # BUS 8.000 V = 2000 x 4 mV in bits 15..3 -> 0x3E80 (+CNVR 0x2); SHUNT -50.00 mV = -5000
    # x 10 uV -> 0xEC78; sent LSB first
    gauge = Ina219(WordBus({0x00: 0x9F39, 0x01: 0x78EC, 0x02: 0x823E}), cells=2,
                   shunt_ohm=0.1, internal_ohm=0.0)
    gauge.probe()
    reading = gauge.read()
    assert reading.voltage_v == pytest.approx(8.000)
    assert reading.current_a == pytest.approx(-0.5)
    assert reading.percent == pytest.approx(83.33, abs=0.01)  # 4.00 V a cell: 80 + 10 x 3/9


def test_ina219_overflow_is_refused():
    with pytest.raises(BatteryError, match="overflow"):
        Ina219(WordBus({0x01: 0, 0x02: 0x833E})).read()


@pytest.mark.parametrize("percent", [95, 80, 60, 40, 20, 10])
def test_max17048_reads_the_twin_pack(percent):
    pack = Pack(cells=1, capacity_ah=5.0)
    pack.set_percent(percent)
    pack.drain(3.0, 0.0)                 # a Pi's load: the terminal voltage sags
    gauge = Max17048(SimI2CBus(pack, "max17048", 0x36), 0x36, cells=1)
    reading = gauge.read()
    assert reading.percent == pytest.approx(percent, abs=1 / 256)
    assert reading.voltage_v == pytest.approx(pack.cell_voltage(), abs=1e-4)


@pytest.mark.parametrize("percent", [90, 70, 50, 30, 10])
def test_ina219_charge_estimate_meets_the_twin_pack(percent):
    """The rest-voltage estimate against an independent discharge model, under load."""
    pack = Pack(cells=2)
    pack.set_percent(percent)
    pack.drain(3.5, 0.0)
    gauge = Ina219(SimI2CBus(pack, "ina219", 0x42, shunt_ohm=0.01), 0x42, cells=2)
    reading = gauge.read()
    assert reading.voltage_v == pytest.approx(pack.cell_voltage() * 2, abs=4e-3)
    assert reading.current_a == pytest.approx(-pack.current_a, abs=1e-3)
    assert reading.percent == pytest.approx(percent, abs=8.0)


def _config(tmp_path, text: str):
    path = tmp_path / "config.toml"
    path.write_text(text)
    return load_config(path)


def test_build_gauge_from_config_and_a_silent_bus(tmp_path):
    assert build_gauge(load_config().battery) is None           # chip "none": a power bank
    config = _config(tmp_path, '[battery]\nchip = "ina219"\ni2c_address = 0x42\ncells = 2\n')
    pack = Pack()
    assert isinstance(build_gauge(config.battery, SimI2CBus(pack, "ina219", 0x42)), Ina219)
    with pytest.raises(BatteryError, match=r"ina219 on /dev/i2c-1 address 0x42: .*Remote I/O"):
        build_gauge(config.battery, SimI2CBus(pack, "ina219", 0x40))


def test_config_refuses_levels_out_of_order_and_the_oled_address(tmp_path):
    with pytest.raises(ConfigError, match="critical_percent = 20 must be below"):
        _config(tmp_path, "[battery]\nlow_percent = 10\ncritical_percent = 20\n")
    with pytest.raises(ConfigError, match="is the OLED's address"):
        _config(tmp_path, '[battery]\nchip = "max17048"\ni2c_address = 0x3C\n')
    with pytest.raises(ConfigError, match="battery.chip"):
        _config(tmp_path, '[battery]\nchip = "bq27441"\n')


def test_the_pack_drains_with_the_load():
    pack = Pack(cells=2)
    pack.drain(4.0, 3600.0)              # an hour at 4 W from the 5 V rail, 90 % converter
    drawn = 4.0 / 0.9 / (pack.cell_voltage() * 2)
    assert 1.0 - pack.soc == pytest.approx(drawn / pack.capacity_ah, rel=0.1)
