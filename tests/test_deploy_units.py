"""systemd units (systemd-analyze verify in a fake root) and the udev rule's syntax."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from smartflash.deploy import layout

REPO = Path(__file__).resolve().parents[1]
UNITS = [REPO / "systemd" / name for name in layout.UNITS]
RULE = REPO / "systemd" / layout.UDEV_RULE.name
SYSTEM_UNITS = Path("/usr/lib/systemd/system")

needs_systemd = pytest.mark.skipif(
    shutil.which("systemd-analyze") is None or not SYSTEM_UNITS.is_dir(),
    reason="systemd-analyze or the system's unit directory is missing")


def unit_entries(path: Path) -> list[tuple[str, str, str]]:
    """(section, key, value) of every assignment; repeated keys are kept (DeviceAllow=)."""
    entries, section = [], ""
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("["):
            section = line.strip("[]")
            continue
        key, _, value = line.partition("=")
        entries.append((section, key.strip(), value.strip()))
    return entries


def values(path: Path, section: str, key: str) -> list[str]:
    return [v for s, k, v in unit_entries(path) if (s, k) == (section, key)]


def executables(path: Path) -> list[str]:
    """Binaries named by Exec*= lines, without systemd's prefixes (+, -, @, !, :)."""
    out = []
    for section, key, value in unit_entries(path):
        if section == "Service" and key.startswith("Exec"):
            out.append(value.lstrip("+-@!:").split()[0])
    return out


def fake_root(tmp_path: Path, units: list[Path]) -> Path:
    """A root holding the system's units, ours, and stub executables for what ours run."""
    root = tmp_path / "root"
    (root / "usr/lib/systemd").mkdir(parents=True)
    shutil.copytree(SYSTEM_UNITS, root / "usr/lib/systemd/system", symlinks=True)
    (root / "etc/systemd/system").mkdir(parents=True)
    for unit in units:
        shutil.copy(unit, root / "etc/systemd/system" / unit.name)
        for binary in executables(unit):
            stub = root / binary.lstrip("/")
            stub.parent.mkdir(parents=True, exist_ok=True)
            stub.write_text("#!/bin/sh\n")
            stub.chmod(0o755)
    return root


def verify(root: Path, names: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        ["systemd-analyze", "verify", "--man=no", f"--root={root}",
         *(f"/etc/systemd/system/{n}" for n in names)],
        capture_output=True, text=True, timeout=60)


@needs_systemd
def test_every_unit_verifies_cleanly(tmp_path):
    root = fake_root(tmp_path, UNITS)
    result = verify(root, [u.name for u in UNITS])
    # verify exits 0 on unknown keys too, so any message about our units is a failure
    assert result.returncode == 0, result.stderr
    ours = [line for line in (result.stdout + result.stderr).splitlines()
            if any(u.name in line for u in UNITS)]
    assert ours == []


@needs_systemd
def test_verify_catches_a_broken_unit(tmp_path):
    broken = tmp_path / "smartflash.service"
    broken.write_text(UNITS[0].read_text().replace("WatchdogSec=", "WatchdogSecs=")
                      .replace("Type=notify", "Type=notifyy"))
    root = fake_root(tmp_path, [broken])
    result = verify(root, [broken.name])
    output = result.stdout + result.stderr
    assert "WatchdogSecs" in output and "notifyy" in output


@needs_systemd
def test_units_enable_into_the_right_targets(tmp_path):
    root = fake_root(tmp_path, UNITS)
    result = subprocess.run(["systemctl", f"--root={root}", "enable", *layout.UNITS],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    system = root / "etc/systemd/system"
    assert (system / "multi-user.target.wants/smartflash.service").is_symlink()
    assert (system / "sysinit.target.wants/smartflash-leds-off.service").is_symlink()


def test_service_contract():
    unit = UNITS[0]

    def one(key: str) -> str:
        (value,) = values(unit, "Service", key)
        return value

    assert one("Type") == "notify"
    assert 0 < int(one("WatchdogSec")) <= 30
    assert one("Restart") == "on-failure"
    # SIGTERM (systemctl stop) exits 128 + 15 after the clean shutdown: not "failed"
    assert one("SuccessExitStatus").split() == ["143"]
    assert one("User") == layout.SERVICE_USER
    assert one("SupplementaryGroups").split() == list(layout.SERVICE_GROUPS)
    assert one("ExecStart").startswith(str(layout.VENV / "bin" / "smartflash") + " run")
    assert one("ExecStopPost") == "+" + str(layout.LEDS_OFF_SCRIPT)
    assert "GPIOZERO_PIN_FACTORY=lgpio" in values(unit, "Service", "Environment")
    # libgphoto2's labels in English (rig/camera_locale.py): the C locale, both variables
    assignments = [a for v in values(unit, "Service", "Environment") for a in v.split()]
    assert {"LANG=C", "LC_ALL=C"} <= set(assignments)
    state = one("StateDirectory")
    assert one("WorkingDirectory") == f"/var/lib/{state}" == str(layout.STATE_DIR)
    allowed = {v.split()[0] for v in values(unit, "Service", "DeviceAllow")}
    assert {"char-gpiochip", "char-i2c", "char-usb_device", "/dev/gpiomem"} <= allowed
    assert one("DevicePolicy") == "closed"
    assert values(unit, "Service", "PrivateDevices") == []   # it would hide /dev/bus/usb
    assert one("ProtectSystem") == "strict"


def test_leds_off_unit_runs_early_at_boot_and_at_shutdown():
    unit = UNITS[1]
    assert values(unit, "Unit", "DefaultDependencies") == ["no"]
    before = values(unit, "Unit", "Before")[0].split()
    assert {"sysinit.target", "shutdown.target", "smartflash.service"} <= set(before)
    assert values(unit, "Unit", "Conflicts") == ["shutdown.target"]
    assert values(unit, "Service", "Type") == ["oneshot"]
    assert values(unit, "Service", "RemainAfterExit") == ["yes"]
    script = str(layout.LEDS_OFF_SCRIPT)
    assert values(unit, "Service", "ExecStart") == values(unit, "Service", "ExecStop") == [script]


# -- udev rule ------------------------------------------------------------------------------

MATCH_KEYS = {"ACTION", "DEVPATH", "KERNEL", "KERNELS", "NAME", "SYMLINK", "SUBSYSTEM",
              "SUBSYSTEMS", "DRIVER", "DRIVERS", "ATTR", "ATTRS", "SYSCTL", "ENV", "CONST",
              "TAG", "TAGS", "TEST", "PROGRAM", "RESULT"}
ASSIGN_KEYS = {"NAME", "SYMLINK", "OWNER", "GROUP", "MODE", "SECLABEL", "ATTR", "SYSCTL", "ENV",
               "TAG", "RUN", "LABEL", "GOTO", "IMPORT", "OPTIONS"}
NEEDS_ATTRIBUTE = {"ATTR", "ATTRS", "ENV", "SYSCTL", "IMPORT", "SECLABEL"}
TOKEN = re.compile(r'\s*([A-Z_]+)(?:\{([^}]*)\})?\s*(==|!=|\+=|-=|:=|=)\s*"((?:[^"\\]|\\.)*)"\s*')


def rule_lines(path: Path) -> list[str]:
    lines, pending = [], ""
    for raw in path.read_text().splitlines():
        if not pending and (not raw.strip() or raw.lstrip().startswith("#")):
            continue
        pending += raw
        if pending.endswith("\\"):
            pending = pending[:-1]
            continue
        lines.append(pending)
        pending = ""
    return lines


def parse_rule(line: str) -> list[tuple[str, str | None, str, str]]:
    """Tokens of one rule line, as udev(7) spells them; AssertionError on anything else."""
    tokens, pos = [], 0
    while pos < len(line):
        match = TOKEN.match(line, pos)
        assert match, f"cannot parse at {line[pos:pos + 30]!r}"
        key, attribute, op, value = match.groups()
        is_match = op in ("==", "!=")
        assert key in (MATCH_KEYS if is_match else ASSIGN_KEYS), f"{key}{op} is not udev"
        assert attribute is not None or key not in NEEDS_ATTRIBUTE, f"{key} needs {{...}}"
        tokens.append((key, attribute, op, value))
        pos = match.end()
        if pos < len(line):
            assert line[pos] == ",", f"expected ',' at {line[pos:pos + 30]!r}"
            pos += 1
    return tokens


def test_udev_rule_syntax():
    rules = [parse_rule(line) for line in rule_lines(RULE)]
    assert len(rules) == 2
    for tokens in rules:
        assert any(op in ("==", "!=") for _k, _a, op, _v in tokens), "a rule without a match"


def test_udev_parser_rejects_what_udev_rejects():
    for bad in ('SUBSYSTEM="usb", MODE="0660"', 'ENV=="x"', 'SUBSYSTEM=="usb" MODE="0660"',
                'SUBSYSTEM==usb'):
        with pytest.raises(AssertionError):
            parse_rule(bad)


def test_stick_mount_runs_systemd_mount_for_the_service_user():
    (mount,) = [t for t in parse_rule(rule_lines(RULE)[1]) if t[0] == "RUN"]
    argv = mount[3].split()
    assert argv[0] == "/usr/bin/systemd-mount" and mount[1] == "program"
    assert f"--owner={layout.SERVICE_USER}" in argv
    assert argv[-2:] == ["$devnode", f"{layout.STICK_MOUNTS}/%k"]
    if shutil.which("systemd-mount"):
        help_text = subprocess.run(["systemd-mount", "--help"], capture_output=True,
                                   text=True, timeout=10).stdout
        for option in (a.split("=")[0] for a in argv if a.startswith("--")):
            assert option in help_text, f"this systemd-mount has no {option}"


def test_camera_rule_gives_ptp_devices_to_plugdev():
    tokens = parse_rule(rule_lines(RULE)[0])
    assert ("ENV", "ID_USB_INTERFACES", "==", "*:060101:*") in tokens
    assert ("GROUP", None, "=", "plugdev") in tokens and "plugdev" in layout.SERVICE_GROUPS


def test_udevadm_verify_where_available():
    udevadm = shutil.which("udevadm")
    if udevadm is None:
        pytest.skip("udevadm missing (package udev); the syntax tests above still ran")
    has_verify = "verify" in subprocess.run([udevadm, "--help"], capture_output=True,
                                            text=True, timeout=10).stdout
    if not has_verify:
        pytest.skip("this udevadm has no 'verify' (systemd < 253)")
    result = subprocess.run([udevadm, "verify", "--resolve-names=never", str(RULE)],
                            capture_output=True, text=True, timeout=30)
    assert result.returncode == 0, result.stdout + result.stderr


@needs_systemd
def test_service_hardening_keeps_exposure_low(tmp_path):
    root = fake_root(tmp_path, UNITS)
    result = subprocess.run(["systemd-analyze", "security", "--offline=yes", f"--root={root}",
                             "--no-pager", "/etc/systemd/system/smartflash.service"],
                            capture_output=True, text=True, timeout=60)
    match = re.search(r"Overall exposure level for smartflash.service: ([\d.]+)", result.stdout)
    if match is None and "--offline" in result.stderr:
        pytest.skip("this systemd-analyze cannot score units offline")
    assert match, result.stdout + result.stderr
    assert float(match.group(1)) <= 2.5     # 1.7 as written; 10 is an unconfined service


POLKIT_RULE = REPO / "systemd" / layout.POLKIT_RULE.name
SERVICE = REPO / "systemd" / "smartflash.service"
# What the rule is asked when logind decides on a request (systemd's org.freedesktop.login1
# policy): the plain power-off, with other users logged in, past an inhibitor, and its
# neighbours that must stay refused.
GRANTED = ("org.freedesktop.login1.power-off",
           "org.freedesktop.login1.power-off-multiple-sessions")
REFUSED = ("org.freedesktop.login1.power-off-ignore-inhibit", "org.freedesktop.login1.reboot",
           "org.freedesktop.login1.suspend", "org.freedesktop.login1.halt",
           "org.freedesktop.systemd1.manage-units", "org.freedesktop.login1.set-wall-message")

POLKIT_HARNESS = """
const fs = require("fs");
const rules = [];
const polkit = {Result: {YES: "yes", NO: "no", NOT_HANDLED: "not-handled"},
                addRule: (f) => rules.push(f)};
eval(fs.readFileSync(process.argv[2], "utf8"));
const out = {};
for (const id of JSON.parse(process.argv[3])) {
  for (const user of JSON.parse(process.argv[4])) {
    const subject = {user: user, local: false, active: false, isInGroup: () => false};
    let answer = "not-handled";
    for (const rule of rules) {
      const r = rule({id: id}, subject);
      if (r !== undefined && r !== "not-handled") { answer = r; break; }
    }
    out[id + " " + user] = answer;
  }
}
console.log(JSON.stringify(out));
"""


def test_power_off_is_the_least_privilege_the_hardened_unit_needs():
    """The service keeps no capabilities and cannot gain any; it powers off by asking logind
    over D-Bus (an AF_UNIX socket the unit allows), and polkit grants exactly that."""
    assert values(SERVICE, "Service", "CapabilityBoundingSet") == [""]
    assert values(SERVICE, "Service", "NoNewPrivileges") == ["yes"]
    assert "AF_UNIX" in values(SERVICE, "Service", "RestrictAddressFamilies")[0].split()
    assert values(SERVICE, "Service", "User") == [layout.SERVICE_USER]
    from smartflash.appliance.power import POWER_OFF

    assert POWER_OFF[:2] == ("systemctl", "poweroff")        # through logind, not reboot(2)
    text = POLKIT_RULE.read_text()
    code = "\n".join(line for line in text.splitlines() if not line.lstrip().startswith("//"))
    assert set(re.findall(r'"(org\.freedesktop\.[\w.-]+)"', code)) == set(GRANTED)
    assert re.findall(r'subject\.user == "([^"]+)"', code) == [layout.SERVICE_USER]
    assert "isInGroup" not in code and "indexOf" not in code and "startsWith" not in code
    assert "polkitd" in layout.APT_PACKAGES


@pytest.mark.skipif(shutil.which("node") is None, reason="node missing (CI installs nodejs)")
def test_polkit_rule_grants_power_off_to_the_service_user_only(tmp_path):
    import json

    harness = tmp_path / "harness.js"
    harness.write_text(POLKIT_HARNESS)
    users = [layout.SERVICE_USER, "pi", "root", "nobody"]
    result = subprocess.run(["node", str(harness), str(POLKIT_RULE),
                             json.dumps([*GRANTED, *REFUSED]), json.dumps(users)],
                            capture_output=True, text=True, timeout=30)
    assert result.returncode == 0, result.stderr
    answers = json.loads(result.stdout)
    for key, answer in answers.items():
        action, user = key.split(" ")
        expected = "yes" if action in GRANTED and user == layout.SERVICE_USER else "not-handled"
        assert answer == expected, key
