"""The 128x64 OLED on I2C, built from config [oled] (luma.oled: ssd1306 or sh1106).

Construction fails with `OledError` naming the bus when the display is absent, so the caller can
carry on without a screen (a failing display never stops the appliance).
"""

from __future__ import annotations

from typing import Any

from smartflash.core.config import OledConfig
from smartflash.core.errors import RigError

WIDTH, HEIGHT = 128, 64


class OledError(RigError, RuntimeError):
    """The OLED could not be opened (no I2C bus, nothing at the address, unknown driver)."""


def build_oled(config: OledConfig, serial: Any | None = None) -> Any:
    """A luma device for the configured driver at i2c_port/i2c_address (persist on exit);
    `serial` replaces the I2C interface (luma's `noop` in tests)."""
    from luma.core.error import DeviceNotFoundError, DevicePermissionError
    from luma.core.interface.serial import i2c
    from luma.oled.device import sh1106, ssd1306

    drivers = {"ssd1306": ssd1306, "sh1106": sh1106}
    if config.driver not in drivers:
        raise OledError(f"unknown OLED driver {config.driver!r}; use ssd1306 or sh1106")
    where = f"/dev/i2c-{config.i2c_port} address {config.i2c_address:#04x}"
    try:
        if serial is None:
            serial = i2c(port=config.i2c_port, address=config.i2c_address)
        device = drivers[config.driver](serial, width=WIDTH, height=HEIGHT,
                                        rotate=config.rotate)
    except (DeviceNotFoundError, DevicePermissionError, OSError) as err:
        raise OledError(f"OLED {config.driver} on {where}: {err}") from err
    # luma's atexit hook blanks the screen; keep the last page (e.g. "stopped") visible.
    device.persist = True
    return device
