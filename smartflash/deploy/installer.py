"""Install Smart Flash on Raspberry Pi OS (Bookworm or later, Pi 4 and Pi 5), and remove it.

Two kinds of step: files laid out under `root` (done here, in Python, so a fake root in CI
shows exactly what lands where), and commands that change the running system (apt-get,
useradd, venv, pip, systemctl), handed to a `Runner`. On the Pi `root` is "/" and the runner
executes them; with any other root the commands are printed, not run: that is the CI mode, and
the way to prepare a mounted SD card from another machine.

Every step checks first and changes only what differs, so running it twice changes nothing.
config.txt and cmdline.txt live on a FAT partition: they are replaced by rename keeping their
mode, and the first change keeps the original as `<name>.smartflash-backup`.
"""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

from smartflash.core.atomic import atomic_write_bytes
from smartflash.core.config import ConfigError, load_config
from smartflash.core.errors import DeployError
from smartflash.deploy import layout
from smartflash.deploy.firmware import (
    FirmwareError,
    config_fragment,
    insert_block,
    leds_off_script,
    remove_block,
    strip_serial_console,
)
from smartflash.deploy.layout import under

Runner = Callable[[Sequence[str]], None]

CONFIG_TEMPLATE = f"""\
# Smart Flash configuration for this device. List only what differs from the shipped defaults
# (see them with `smartflash config`); after changing [leds] pins run `sudo smartflash install`
# again so the firmware settings and the LED-off script follow.

[storage]
# The service's state directory: the same place whoever runs `smartflash doctor`.
data_root = "{layout.DATA_ROOT}"
"""


class InstallError(DeployError, RuntimeError):
    """The installer cannot go on (the message names the file or command and the fix)."""


def run_command(argv: Sequence[str]) -> None:
    """The runner used on the Pi: run `argv`, fail with its output on a non-zero exit."""
    print(f"run: {shlex.join(argv)}", flush=True)
    try:
        subprocess.run(list(argv), check=True)
    except FileNotFoundError as err:
        raise InstallError(f"{argv[0]} not found: is this Raspberry Pi OS?") from err
    except subprocess.CalledProcessError as err:
        raise InstallError(f"'{shlex.join(argv)}' failed with exit status {err.returncode}; "
                           "fix the cause shown above and run the installer again") from err


def print_command(argv: Sequence[str]) -> None:
    """The runner for a root other than "/": list the command for whoever boots that system."""
    print(f"not run (not the live system): {shlex.join(argv)}")


def _names_in(path: Path) -> set[str]:
    """The first field of each line of a passwd or group file (empty when missing)."""
    if not path.is_file():
        return set()
    return {line.split(":", 1)[0] for line in path.read_text("utf-8").splitlines() if line}


@dataclass
class Installer:
    """Lays out Smart Flash under `root`; `source` is the project checkout to pip-install."""

    root: Path
    source: Path
    run: Runner
    say: Callable[[str], None] = print
    changed: list[str] = field(default_factory=list)

    # -- helpers -------------------------------------------------------------------------

    def path(self, target: PurePosixPath) -> Path:
        return under(self.root, target)

    def _write(self, target: PurePosixPath, data: bytes, mode: int = 0o644) -> None:
        path = self.path(target)
        if path.is_file() and path.read_bytes() == data and (path.stat().st_mode & 0o777) == mode:
            return
        atomic_write_bytes(path, data)
        path.chmod(mode)
        self._changed(f"wrote {target}")

    def _link(self, target: PurePosixPath, points_to: str) -> None:
        path = self.path(target)
        if path.is_symlink() and os.readlink(path) == points_to:
            return
        if path.exists() or path.is_symlink():
            raise InstallError(f"{target} exists and is not the link this installer makes; "
                               "move it away and install again")
        path.parent.mkdir(parents=True, exist_ok=True)
        path.symlink_to(points_to)
        self._changed(f"linked {target} -> {points_to}")

    def _remove(self, target: PurePosixPath) -> None:
        path = self.path(target)
        if path.is_symlink() or path.exists():
            path.unlink()
            self._changed(f"removed {target}")

    def _changed(self, what: str) -> None:
        self.changed.append(what)
        self.say(what)

    def _edit_boot_file(self, path: Path, new_text: str) -> bool:
        """Replace a boot-partition file, keeping the first original as a backup."""
        old_text = path.read_text("utf-8")
        if new_text == old_text:
            return False
        backup = path.with_name(path.name + layout.BACKUP_SUFFIX)
        if not backup.exists():
            shutil.copyfile(path, backup)
            self._changed(f"backup of {path.name} in {backup.name}")
        # Keep the file's mode: on FAT it is what the mount gives, on ext4 what it had.
        atomic_write_bytes(path, new_text.encode("utf-8"), mode=path.stat().st_mode & 0o777)
        self._changed(f"edited {path.relative_to(self.root)}")
        return True

    def _boot_dir(self) -> Path:
        boot = layout.boot_dir(self.root)
        if boot is None:
            tried = " or ".join(str(d / "config.txt") for d in layout.BOOT_DIRS)
            raise InstallError(f"no {tried} under {self.root}: this is not Raspberry Pi OS; "
                               "run the installer on the Pi (or pass --root of its SD card)")
        return boot

    # -- install -------------------------------------------------------------------------

    def install(self, config_file: Path | None = None) -> list[str]:
        """Install or update everything; returns what changed (empty on a second run)."""
        self._check_source()
        boot = self._boot_dir()      # first: nothing changes on a machine that is not a Pi
        self.run(["apt-get", "install", "-y", "--no-install-recommends", *layout.APT_PACKAGES])
        self._user()
        self._venv()
        config = self._config(config_file)
        self._write(layout.LEDS_OFF_SCRIPT, leds_off_script(config).encode(), 0o755)
        self._link(layout.CLI_LINK, str(layout.VENV / "bin" / "smartflash"))
        for unit in layout.UNITS:
            self._write(layout.UNIT_DIR / unit, (self.source / "systemd" / unit).read_bytes())
        for rule in (layout.UDEV_RULE, layout.POLKIT_RULE):
            self._write(rule, (self.source / "systemd" / rule.name).read_bytes())
        self._write(layout.MODULES_LOAD, b"# /dev/i2c-1 for the Smart Flash OLED\ni2c-dev\n")
        self.path(layout.STICK_MOUNTS).mkdir(parents=True, exist_ok=True)
        self._mask_gvfs()
        config_txt = boot / "config.txt"
        try:
            firmware_changed = self._edit_boot_file(
                config_txt, insert_block(config_txt.read_text("utf-8"), config_fragment(config),
                                         str(config_txt)))
        except FirmwareError as err:
            raise InstallError(str(err)) from err
        cmdline = boot / "cmdline.txt"
        if cmdline.is_file():
            firmware_changed |= self._edit_boot_file(
                cmdline, strip_serial_console(cmdline.read_text("utf-8"))[0])
        self.run(["systemctl", "daemon-reload"])
        self.run(["systemctl", "enable", *layout.UNITS])
        self.run(["udevadm", "control", "--reload-rules"])
        self.say("installed; " + ("reboot to apply the firmware settings, then run "
                                  "`smartflash doctor`" if firmware_changed
                                  else "run `smartflash doctor` to check the rig"))
        return self.changed

    def _check_source(self) -> None:
        needed = ["pyproject.toml", *(f"systemd/{u}" for u in layout.UNITS),
                  f"systemd/{layout.UDEV_RULE.name}", f"systemd/{layout.POLKIT_RULE.name}"]
        missing = [n for n in needed if not (self.source / n).is_file()]
        if missing:
            raise InstallError(f"{self.source} is not a Smart Flash checkout (missing "
                               f"{', '.join(missing)}); run firmware/install.sh from a clone "
                               "of the repository, or pass --source DIR")

    def _user(self) -> None:
        groups = _names_in(self.path(PurePosixPath("/etc/group")))
        for group in layout.SERVICE_GROUPS:
            if group not in groups:
                self.run(["groupadd", "--system", group])
        joined = ",".join(layout.SERVICE_GROUPS)
        if layout.SERVICE_USER in _names_in(self.path(PurePosixPath("/etc/passwd"))):
            self.run(["usermod", "--append", "--groups", joined, layout.SERVICE_USER])
        else:
            self.run(["useradd", "--system", "--user-group", "--home-dir",
                      str(layout.STATE_DIR), "--no-create-home", "--shell", "/usr/sbin/nologin",
                      "--groups", joined, layout.SERVICE_USER])

    def _venv(self) -> None:
        if not self.path(layout.VENV / "bin" / "python").exists():
            # System site packages: lgpio comes from python3-lgpio (no aarch64 wheel on PyPI).
            self.run(["python3", "-m", "venv", "--system-site-packages", str(layout.VENV)])
        self.run([str(layout.VENV / "bin" / "pip"), "install", "--upgrade", str(self.source)])

    def _config(self, config_file: Path | None):
        target = self.path(layout.CONFIG_FILE)
        if config_file is not None:
            data = Path(config_file).read_bytes()
            if target.is_file() and target.read_bytes() != data:
                shutil.copyfile(target, target.with_name(target.name + ".previous"))
                self._changed(f"kept the previous {layout.CONFIG_FILE} as config.toml.previous")
            self._write(layout.CONFIG_FILE, data)
        elif not target.exists():
            self._write(layout.CONFIG_FILE, CONFIG_TEMPLATE.encode())
        try:
            return load_config(target)
        except ConfigError as err:
            raise InstallError(f"{err} (fix {layout.CONFIG_FILE}, then install again)") from err

    def _mask_gvfs(self) -> None:
        """Mask the desktop's camera importer for all users (it claims the camera's USB)."""
        link = self.path(layout.GVFS_MASK)
        if link.is_symlink() and os.readlink(link) == "/dev/null":
            return
        if link.exists() or link.is_symlink():
            raise InstallError(f"{layout.GVFS_MASK} exists and is not a mask; remove it, or "
                               f"mask it: sudo systemctl --global mask {layout.GVFS_MONITOR}")
        link.parent.mkdir(parents=True, exist_ok=True)
        link.symlink_to("/dev/null")
        self._changed(f"masked {layout.GVFS_MONITOR} for all users")

    # -- uninstall -----------------------------------------------------------------------

    def uninstall(self, purge: bool = False) -> list[str]:
        """Remove units, rule, script and firmware block; `purge` also the venv, config, user.

        Sessions and calibrations under the data root are never removed.
        """
        self.run(["systemctl", "disable", "--now", *layout.UNITS])
        for unit in layout.UNITS:
            self._remove(layout.UNIT_DIR / unit)
        for target in (layout.UDEV_RULE, layout.POLKIT_RULE, layout.LEDS_OFF_SCRIPT,
                       layout.MODULES_LOAD, layout.CLI_LINK):
            self._remove(target)
        if os.path.islink(self.path(layout.GVFS_MASK)):
            self._remove(layout.GVFS_MASK)
        boot = layout.boot_dir(self.root)
        if boot is not None:
            self._unedit_boot(boot)
        self.run(["systemctl", "daemon-reload"])
        self.run(["udevadm", "control", "--reload-rules"])
        if purge:
            for target in (layout.PREFIX, layout.CONFIG_FILE.parent):
                if self.path(target).exists():
                    shutil.rmtree(self.path(target))
                    self._changed(f"removed {target}")
            if layout.SERVICE_USER in _names_in(self.path(PurePosixPath("/etc/passwd"))):
                self.run(["userdel", layout.SERVICE_USER])
        self.say(f"uninstalled; data under {layout.STATE_DIR} is kept")
        return self.changed

    def _unedit_boot(self, boot: Path) -> None:
        config_txt = boot / "config.txt"
        try:
            self._edit_boot_file(config_txt, remove_block(config_txt.read_text("utf-8"),
                                                          str(config_txt)))
        except FirmwareError as err:
            raise InstallError(str(err)) from err
        cmdline = boot / "cmdline.txt"
        backup = cmdline.with_name(cmdline.name + layout.BACKUP_SUFFIX)
        if cmdline.is_file() and backup.is_file():
            original = backup.read_text("utf-8")
            current = cmdline.read_text("utf-8")
            if current != original and current == strip_serial_console(original)[0]:
                self._edit_boot_file(cmdline, original)
            elif current != original:
                self.say(f"{cmdline.name} was changed since install; left as is (the original "
                         f"is in {backup.name})")


def default_source() -> Path | None:
    """The checkout this code runs from, when it runs from one."""
    top = Path(__file__).resolve().parents[2]
    return top if (top / "pyproject.toml").is_file() else None


def make_installer(root: Path, source: Path | None, say: Callable[[str], None] = print,
                   runner: Runner | None = None) -> Installer:
    """An Installer for `root`, running commands only when `root` is the live system."""
    chosen = source or default_source()
    if chosen is None:
        raise InstallError("cannot find the Smart Flash checkout to install; pass --source DIR")
    live = Path(root).resolve() == Path("/")
    if live and runner is None and os.geteuid() != 0:
        raise InstallError("the installer changes system files: run it with sudo")
    return Installer(root=Path(root), source=Path(chosen).resolve(),
                     run=runner or (run_command if live else print_command), say=say)
