"""Where the installer puts things on the Pi: one list, used by installer, doctor and units.

Paths are absolute on the target system; `under(root, path)` maps them into a fake root for
tests. Keep them in step with systemd/smartflash.service and systemd/90-smartflash.rules.
"""

from __future__ import annotations

from pathlib import Path, PurePosixPath

SERVICE_USER = "smartflash"
# gpio: /dev/gpiochip* and /dev/gpiomem; i2c: /dev/i2c-*; plugdev: the camera's USB device.
SERVICE_GROUPS = ("gpio", "i2c", "plugdev")
# Raspberry Pi OS packages: the venv module, lgpio (no aarch64 wheel on PyPI), i2cdetect, and
# libturbojpeg (the solver decodes JPEGs to planes with it: half the time of OpenCV's decode).
# polkitd: the rule that lets the service user (and only it) power off on a critical battery.
APT_PACKAGES = ("python3-venv", "python3-lgpio", "i2c-tools", "libturbojpeg0", "polkitd")

PREFIX = PurePosixPath("/opt/smartflash")
VENV = PREFIX / "venv"
STATE_DIR = PurePosixPath("/var/lib/smartflash")          # systemd StateDirectory=, the home
CONFIG_FILE = PurePosixPath("/etc/smartflash/config.toml")
UNIT_DIR = PurePosixPath("/etc/systemd/system")
UNITS = ("smartflash.service", "smartflash-leds-off.service")
UDEV_RULE = PurePosixPath("/etc/udev/rules.d/90-smartflash.rules")
POLKIT_RULE = PurePosixPath("/etc/polkit-1/rules.d/50-smartflash-poweroff.rules")
LEDS_OFF_SCRIPT = PurePosixPath("/usr/local/sbin/smartflash-leds-off")
CLI_LINK = PurePosixPath("/usr/local/bin/smartflash")    # `smartflash doctor` on the PATH
DATA_ROOT = STATE_DIR / "data"                           # storage.data_root of the installed config
MODULES_LOAD = PurePosixPath("/etc/modules-load.d/smartflash.conf")
STICK_MOUNTS = PurePosixPath("/media/smartflash")        # one automount per stick partition
# Masking the desktop's camera importer for every user: a link to /dev/null, as
# `systemctl --global mask` makes it.
GVFS_MONITOR = "gvfs-gphoto2-volume-monitor.service"
GVFS_MASK = PurePosixPath("/etc/systemd/user") / GVFS_MONITOR
GVFS_UNIT_DIRS = (PurePosixPath("/usr/lib/systemd/user"), PurePosixPath("/lib/systemd/user"))
# Bookworm mounts the boot partition at /boot/firmware; older releases at /boot.
BOOT_DIRS = (PurePosixPath("/boot/firmware"), PurePosixPath("/boot"))
BACKUP_SUFFIX = ".smartflash-backup"


def under(root: Path, path: PurePosixPath) -> Path:
    """`path` (absolute on the target) inside `root` (a fake root in tests, "/" on the Pi)."""
    return Path(root) / path.relative_to("/")


def boot_dir(root: Path) -> Path | None:
    """The boot partition holding config.txt, or None (not a Raspberry Pi)."""
    for candidate in BOOT_DIRS:
        folder = under(root, candidate)
        if (folder / "config.txt").is_file():
            return folder
    return None
