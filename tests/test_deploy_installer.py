"""The installer against a fake root: files laid out, commands recorded, idempotent, undone."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

from smartflash.core.config import load_config
from smartflash.deploy import layout
from smartflash.deploy.firmware import BEGIN, config_fragment, find_block, leds_off_script
from smartflash.deploy.installer import Installer, InstallError
from smartflash.deploy.layout import under

REPO = Path(__file__).resolve().parents[1]
CONFIG_TXT = "dtparam=audio=on\narm_64bit=1\n\n[pi4]\narm_boost=1\n"
CMDLINE = "console=serial0,115200 console=tty1 root=PARTUUID=4e639091-02 rootwait\n"


@pytest.fixture
def pi_root(tmp_path):
    """A fake Raspberry Pi OS root: boot partition, passwd and group (no i2c group yet)."""
    root = tmp_path / "root"
    boot = root / "boot/firmware"
    boot.mkdir(parents=True)
    (boot / "config.txt").write_text(CONFIG_TXT)
    (boot / "cmdline.txt").write_text(CMDLINE)
    (root / "etc").mkdir()
    (root / "etc/passwd").write_text("root:x:0:0:root:/root:/bin/bash\n")
    (root / "etc/group").write_text("root:x:0:\ngpio:x:997:\nplugdev:x:46:\n")
    return root


class Recorder:
    def __init__(self):
        self.calls: list[list[str]] = []

    def __call__(self, argv):
        self.calls.append(list(argv))

    def named(self, program: str) -> list[list[str]]:
        return [c for c in self.calls if c[0] == program]


def make(root: Path) -> tuple[Installer, Recorder]:
    recorder = Recorder()
    return Installer(root=root, source=REPO, run=recorder, say=lambda _m: None), recorder


def snapshot(root: Path) -> dict[str, tuple[bytes | str, int]]:
    out = {}
    for path in sorted(root.rglob("*")):
        key = str(path.relative_to(root))
        if path.is_symlink():
            out[key] = (os.readlink(path), 0)
        elif path.is_file():
            out[key] = (path.read_bytes(), path.stat().st_mode & 0o777)
    return out


def test_install_lays_out_every_file(pi_root):
    installer, recorder = make(pi_root)
    installer.install()
    config = load_config(under(pi_root, layout.CONFIG_FILE))
    for unit in layout.UNITS:
        installed = under(pi_root, layout.UNIT_DIR / unit)
        assert installed.read_bytes() == (REPO / "systemd" / unit).read_bytes()
        assert installed.stat().st_mode & 0o777 == 0o644
    for target in (layout.UDEV_RULE, layout.POLKIT_RULE):
        rule = under(pi_root, target)
        assert rule.read_bytes() == (REPO / "systemd" / rule.name).read_bytes()
        assert rule.stat().st_mode & 0o777 == 0o644
    script = under(pi_root, layout.LEDS_OFF_SCRIPT)
    assert script.read_text() == leds_off_script(config)
    assert script.stat().st_mode & 0o777 == 0o755
    assert os.readlink(under(pi_root, layout.CLI_LINK)) == str(layout.VENV / "bin/smartflash")
    assert config.storage.root == Path(str(layout.DATA_ROOT))
    assert "i2c-dev" in under(pi_root, layout.MODULES_LOAD).read_text().split()
    assert under(pi_root, layout.STICK_MOUNTS).is_dir()
    mask = under(pi_root, layout.GVFS_MASK)
    assert mask.is_symlink() and os.readlink(mask) == "/dev/null"

    boot = pi_root / "boot/firmware"
    text = (boot / "config.txt").read_text()
    assert text.startswith(CONFIG_TXT) and find_block(text) is not None
    assert config_fragment(config) in text
    assert (boot / "config.txt.smartflash-backup").read_text() == CONFIG_TXT
    assert "console=serial0" not in (boot / "cmdline.txt").read_text()
    assert "console=tty1" in (boot / "cmdline.txt").read_text()
    assert (boot / "cmdline.txt.smartflash-backup").read_text() == CMDLINE


def test_install_commands_create_user_venv_and_enable_the_service(pi_root):
    installer, recorder = make(pi_root)
    installer.install()
    assert recorder.calls[0][:2] == ["apt-get", "install"]
    assert "python3-lgpio" in recorder.calls[0]
    assert recorder.named("groupadd") == [["groupadd", "--system", "i2c"]]   # gpio existed
    (useradd,) = recorder.named("useradd")
    assert useradd[-1] == layout.SERVICE_USER and "--system" in useradd
    assert useradd[useradd.index("--groups") + 1] == "gpio,i2c,plugdev"
    assert useradd[useradd.index("--home-dir") + 1] == str(layout.STATE_DIR)
    assert ["python3", "-m", "venv", "--system-site-packages", str(layout.VENV)] \
        in recorder.calls
    assert [str(layout.VENV / "bin/pip"), "install", "--upgrade", str(REPO)] in recorder.calls
    assert ["systemctl", "enable", *layout.UNITS] in recorder.calls
    assert recorder.calls.index(["systemctl", "daemon-reload"]) < \
        recorder.calls.index(["systemctl", "enable", *layout.UNITS])


def test_second_install_changes_nothing(pi_root):
    first, _ = make(pi_root)
    first.install()
    # what the recorded commands would have done on a real system
    with open(pi_root / "etc/passwd", "a") as passwd:
        passwd.write(f"{layout.SERVICE_USER}:x:998:998::/var/lib/smartflash:/usr/sbin/nologin\n")
    with open(pi_root / "etc/group", "a") as group:
        group.write("i2c:x:998:\n")
    venv_python = under(pi_root, layout.VENV / "bin/python")
    venv_python.parent.mkdir(parents=True)
    venv_python.write_text("")
    before = snapshot(pi_root)

    second, recorder = make(pi_root)
    assert second.install() == []
    assert snapshot(pi_root) == before
    assert recorder.named("useradd") == [] and recorder.named("groupadd") == []
    assert recorder.named("usermod") == [["usermod", "--append", "--groups", "gpio,i2c,plugdev",
                                          layout.SERVICE_USER]]
    assert not [c for c in recorder.calls if c[1:3] == ["-m", "venv"]]


def test_new_pin_map_updates_block_and_script_and_keeps_the_first_backup(pi_root):
    make(pi_root)[0].install()
    installer, _ = make(pi_root)
    changed = installer.install(REPO / "hardware" / "new-build.toml")
    assert any("config.toml" in c for c in changed)
    previous = under(pi_root, layout.CONFIG_FILE).with_name("config.toml.previous")
    assert "data_root" in previous.read_text()        # the template it replaced
    config = load_config(under(pi_root, layout.CONFIG_FILE))
    assert config.leds.pins == load_config(REPO / "hardware/new-build.toml").leds.pins
    text = (pi_root / "boot/firmware/config.txt").read_text()
    assert "gpio=16,17,18,22,23,24,25,27=op,dl" in text and text.count(BEGIN) == 1
    assert 'PINS="27 17 22 23 24 25 16 18"' in under(pi_root, layout.LEDS_OFF_SCRIPT).read_text()
    backup = pi_root / "boot/firmware/config.txt.smartflash-backup"
    assert backup.read_text() == CONFIG_TXT


def test_uninstall_restores_the_boot_files_and_removes_what_install_added(pi_root):
    original = snapshot(pi_root)
    make(pi_root)[0].install()
    installer, recorder = make(pi_root)
    installer.uninstall()
    assert ["systemctl", "disable", "--now", *layout.UNITS] == recorder.calls[0]
    boot = pi_root / "boot/firmware"
    assert (boot / "config.txt").read_text() == CONFIG_TXT
    assert (boot / "cmdline.txt").read_text() == CMDLINE
    for target in (*(layout.UNIT_DIR / u for u in layout.UNITS), layout.UDEV_RULE,
                   layout.POLKIT_RULE, layout.LEDS_OFF_SCRIPT, layout.MODULES_LOAD,
                   layout.GVFS_MASK, layout.CLI_LINK):
        assert not os.path.lexists(under(pi_root, target)), target
    # kept: the config and the backups; nothing else of the original changed
    assert under(pi_root, layout.CONFIG_FILE).is_file()
    left = snapshot(pi_root)
    assert {k: v for k, v in left.items() if k in original} == original


def test_purge_removes_venv_config_and_user(pi_root):
    make(pi_root)[0].install()
    under(pi_root, layout.VENV / "bin").mkdir(parents=True)
    with open(pi_root / "etc/passwd", "a") as passwd:
        passwd.write(f"{layout.SERVICE_USER}:x:998:998::/var/lib/smartflash:/usr/sbin/nologin\n")
    installer, recorder = make(pi_root)
    installer.uninstall(purge=True)
    assert not under(pi_root, layout.PREFIX).exists()
    assert not under(pi_root, layout.CONFIG_FILE).exists()
    assert recorder.named("userdel") == [["userdel", layout.SERVICE_USER]]


def test_not_a_pi_changes_nothing(tmp_path):
    installer, recorder = make(tmp_path)
    with pytest.raises(InstallError, match="config.txt"):
        installer.install()
    assert recorder.calls == [] and list(tmp_path.iterdir()) == []


def test_bad_config_is_refused_naming_the_file(pi_root, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[leds]\npins = [2, 17]\n")
    installer, _ = make(pi_root)
    with pytest.raises(InstallError, match=r"leds.pins\[0\] = 2 clashes with I2C"):
        installer.install(bad)
    assert find_block((pi_root / "boot/firmware/config.txt").read_text()) is None


def test_damaged_block_is_refused(pi_root):
    config_txt = pi_root / "boot/firmware/config.txt"
    config_txt.write_text(CONFIG_TXT + BEGIN + "\n")
    installer, _ = make(pi_root)
    with pytest.raises(InstallError, match="markers are damaged"):
        installer.install()


def test_cli_with_a_fake_root_prints_the_commands(pi_root, capsys):
    from smartflash.cli import main

    assert main(["install", "--root", str(pi_root), "--source", str(REPO)]) == 0
    out = capsys.readouterr().out
    assert "not run (not the live system): apt-get install" in out
    assert "reboot" in out
    assert main(["install", "--root", str(pi_root), "--uninstall"]) == 0
    assert (pi_root / "boot/firmware/config.txt").read_text() == CONFIG_TXT


def test_bootstrap_runs_with_the_system_python_alone(pi_root):
    """firmware/install.sh runs before any venv exists: standard library only."""
    python = shutil.which("python3", path="/usr/bin:/bin")
    if python is None or subprocess.run([python, "-c", "import tomllib"]).returncode != 0:
        pytest.skip("no system python3 >= 3.11 here")
    if subprocess.run([python, "-c", "import numpy"], capture_output=True).returncode == 0:
        pytest.skip("the system python3 has numpy: it would not prove stdlib-only")
    result = subprocess.run([str(REPO / "firmware/install.sh"), "--root", str(pi_root)],
                            env={"PATH": "/usr/bin:/bin"}, capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 0, result.stderr
    assert under(pi_root, layout.UNIT_DIR / "smartflash.service").is_file()
