"""What the appliance does with the battery: read the gauge, refuse new work when low, power
off safely when critical.

The gauge (rig.battery) is read every `battery.poll_s`. Below `low_percent` no capture,
calibration or export starts; below `critical_percent` the appliance stops its job, forces the
LEDs low, syncs the file systems and asks systemd to power off. A gauge that fails to answer
leaves the last reading standing and is reported in the header ("BAT?"), never as an empty
battery: a loose I2C wire must not switch the box off.

Power-off goes through logind (`systemctl poweroff` as the service user), which polkit allows
for exactly that user and action (systemd/50-smartflash-poweroff.rules, installed by the
installer): the service itself keeps no capabilities.
"""

from __future__ import annotations

import logging
import subprocess
from collections.abc import Callable

from smartflash.core.config import BatteryConfig
from smartflash.rig.battery import BatteryError, BatteryReading, Gauge

log = logging.getLogger(__name__)

POWER_OFF = ("systemctl", "poweroff", "--no-wall")


def systemd_power_off() -> None:
    """Ask logind to power the Pi off (polkit decides; a refusal is logged)."""
    try:
        subprocess.run(POWER_OFF, check=True, timeout=30, capture_output=True, text=True)
    except (OSError, subprocess.SubprocessError) as err:
        stderr = getattr(err, "stderr", "") or ""
        log.error("power off refused: %s %s", err, stderr.strip())


class PowerMonitor:
    """The last gauge reading and the decisions taken from it."""

    def __init__(self, gauge: Gauge | None, config: BatteryConfig,
                 clock: Callable[[], float]) -> None:
        self.gauge, self.config, self._clock = gauge, config, clock
        self.reading: BatteryReading | None = None
        self.failing = False
        self._last = -1e9

    def poll(self) -> bool:
        """Read the gauge if `poll_s` has passed; True when what the header shows changed."""
        now = self._clock()
        if self.gauge is None or now - self._last < self.config.poll_s:
            return False
        self._last = now
        before = self.label()
        try:
            self.reading = self.gauge.read()
            self.failing = False
        except (BatteryError, OSError) as err:
            if not self.failing:
                log.warning("battery gauge: %s", err)
            self.failing = True
        return self.label() != before

    @property
    def percent(self) -> float | None:
        return None if self.reading is None else self.reading.percent

    def low(self) -> bool:
        """Too little charge to start a capture, calibration or export."""
        return self.percent is not None and self.percent < self.config.low_percent

    def critical(self) -> bool:
        """So little charge that the box must stop and power off now (a failing gauge's old
        reading does not count)."""
        return (not self.failing and self.percent is not None
                and self.percent < self.config.critical_percent)

    def label(self) -> str | None:
        """The header's text: "87%", "BAT?" while the gauge fails, None without a gauge."""
        if self.gauge is None:
            return None
        if self.failing or self.percent is None:
            return "BAT?"
        return f"{self.percent:.0f}%"
