"""The appliance on a battery: the charge in the OLED header, no new work when low, a safe stop
and power-off when critical, a silent gauge never taken for an empty battery."""

from __future__ import annotations

import time

import pytest
from ledcheck import all_low
from test_appliance_helpers import QuickSolver, make_rig, pump

from smartflash.appliance import controller as controller_module
from smartflash.appliance.controller import LOW_BATTERY
from smartflash.core.config import load_config
from smartflash.core.session import read_manifest, verify_session

PINS = [27, 17, 22, 23, 4, 14, 15, 18]
BATTERY = """[battery]
chip = "{chip}"
i2c_address = {address}
cells = {cells}
poll_s = 0.5
low_percent = 20.0
critical_percent = 5.0
"""


@pytest.fixture(params=[("max17048", "0x36", 1), ("ina219", "0x42", 2)], ids=lambda p: p[0])
def rig(request, tmp_path, mock_factory):
    chip, address, cells = request.param
    path = tmp_path / "battery.toml"
    path.write_text(BATTERY.format(chip=chip, address=address, cells=cells))
    world, appliance = make_rig(tmp_path, mock_factory, config=load_config(path),
                                solver=QuickSolver(delay_s=0.05))
    ctl = appliance.controller
    world.set_charge(80)
    ctl.start()
    pump(ctl)
    yield world, ctl
    ctl.shutdown()
    appliance.close()
    world.close()


def _until_header(ctl, text: str, timeout_s: float = 5.0) -> None:
    pump(ctl, timeout_s=timeout_s, until=lambda: ctl.last_page.lines[0].endswith(text))


def _percent(ctl) -> str:
    return ctl.last_page.lines[0].rsplit(" ", 1)[-1]


def test_the_header_shows_the_charge_on_every_page(rig):
    world, ctl = rig
    pump(ctl, until=lambda: ctl.power.reading is not None)
    ctl.render()
    shown = float(_percent(ctl).rstrip("%"))
    assert shown == pytest.approx(80, abs=10)       # ina219: estimated from the voltage
    assert ctl.last_page.lines[0].startswith("READY")
    ctl.post("mode_press")
    pump(ctl)
    assert ctl.last_page.lines[0].startswith("CAPTURE MODE") and _percent(ctl).endswith("%")
    world.set_charge(40)
    pump(ctl, timeout_s=5, until=lambda: abs(float(_percent(ctl).rstrip("%")) - 40) < 10)


def test_low_battery_refuses_new_captures_calibrations_and_exports(rig):
    world, ctl = rig
    world.set_charge(14)
    pump(ctl, timeout_s=5, until=lambda: ctl.power.low())
    for event in ("shutter", "mode_hold"):
        ctl.post(event)
        pump(ctl, until=lambda: LOW_BATTERY in ctl.last_page.lines)
        assert ctl.state == "idle"
    assert ctl.store.sessions() == []
    # a session captured while charged is not exported while low
    world.set_charge(60)
    pump(ctl, timeout_s=5, until=lambda: not ctl.power.low())
    ctl.post("shutter")
    pump(ctl)
    assert len(ctl.store.sessions()) == 1
    world.set_charge(14)
    pump(ctl, timeout_s=5, until=lambda: ctl.power.low())
    world.insert_stick()
    pump(ctl, until=lambda: LOW_BATTERY in ctl.last_page.lines)
    pump(ctl)
    assert ctl.state == "idle" and not (world.stick_files() / "smartflash").exists()
    assert not world.powered_off.is_set()


def test_critical_battery_stops_the_capture_syncs_and_powers_off(rig, monkeypatch):
    world, ctl = rig
    order = []
    monkeypatch.setattr(controller_module.os, "sync", lambda: order.append("sync"))
    real_power_off = world.power_off
    ctl._power_off = lambda: (order.append("power_off"), real_power_off())
    slow = world.camera.capture

    def capture():
        time.sleep(0.1)
        return slow()

    world.camera.capture = capture
    ctl.post("shutter")
    pump(ctl, until=lambda: ctl.state == "capturing")
    world.set_charge(3)
    pump(ctl, timeout_s=10, until=world.powered_off.is_set)
    assert ctl.state == "powering_off"
    assert order == ["sync", "power_off"]
    assert not ctl.worker.busy                     # the capture job ended before power-off
    assert all_low(world.factory, PINS) and not ctl.ring.armed
    (session,) = ctl.store.sessions()
    assert read_manifest(session)["status"] in ("complete", "incomplete")
    assert verify_session(session) == []
    assert ctl.last_page.lines[0].startswith("BATTERY EMPTY")


def test_a_silent_gauge_is_not_an_empty_battery(rig):
    world, ctl = rig
    pump(ctl, until=lambda: ctl.power.reading is not None)
    world.set_charge(3)
    world.i2c.failing = True
    _until_header(ctl, "BAT?")
    deadline = time.monotonic() + 1.2               # two more polls, still failing
    pump(ctl, until=lambda: time.monotonic() > deadline)
    assert ctl.state == "idle" and not world.powered_off.is_set()
    world.i2c.failing = False                      # the wire is back: 3 % is real
    pump(ctl, timeout_s=5, until=world.powered_off.is_set)
    assert ctl.state == "powering_off"


def test_power_off_asks_logind_and_logs_a_refusal(monkeypatch, caplog):
    import subprocess

    from smartflash.appliance import power

    calls = []

    def refused(argv, **kwargs):
        calls.append(argv)
        raise subprocess.CalledProcessError(1, argv, stderr="Access denied")

    monkeypatch.setattr(power.subprocess, "run", refused)
    power.systemd_power_off()
    assert [list(argv) for argv in calls] == [["systemctl", "poweroff", "--no-wall"]]
    assert "power off refused" in caplog.text and "Access denied" in caplog.text


def test_the_first_page_already_shows_the_charge(rig):
    from smartflash.appliance import pages
    from smartflash.appliance.states import BY_NAME

    world, ctl = rig
    _, first = world.oled.frames[0]
    starting = BY_NAME["starting"].page(ctl)
    unknown = pages.with_battery(starting, "BAT?").image.convert("1")
    assert list(first.convert("1").getdata()) != list(unknown.getdata())
    title = first.convert("1").crop((90, 0, 128, pages.TITLE_H))
    assert any(v == 0 for v in title.getdata())       # dark text in the bar: the charge
