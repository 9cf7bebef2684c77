"""`smartflash run` as the service runs it: real gphoto2 adapter (libgphoto2's virtual camera),
no OLED on this machine, sd_notify to a socket, SIGTERM for a clean stop."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time

from PIL import Image


def test_service_reports_ready_and_stops_on_sigterm(tmp_path):
    vcamera = tmp_path / "vcamera"
    vcamera.mkdir()
    Image.new("RGB", (64, 48), (200, 120, 40)).save(vcamera / "frame.jpg", quality=90)
    config = tmp_path / "config.toml"
    config.write_text(f'[storage]\ndata_root = "{tmp_path / "data"}"\n[oled]\ni2c_port = 9\n')
    address = str(tmp_path / "notify.sock")
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind(address)
    server.settimeout(30)
    env = {k: v for k, v in os.environ.items() if k not in ("IOLIBS", "CAMLIBS")}
    env.update({"VCAMERADIR": str(vcamera), "GPIOZERO_PIN_FACTORY": "mock",
                "SMARTFLASH_CONFIG": str(config), "NOTIFY_SOCKET": address,
                "WATCHDOG_USEC": "1000000"})
    proc = subprocess.Popen([sys.executable, "-m", "smartflash", "run"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=tmp_path)
    messages = []
    try:
        messages.append(server.recv(4096).decode())
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and "WATCHDOG=1" not in messages:
            messages.append(server.recv(4096).decode())
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
        server.settimeout(0.5)
        try:
            while True:
                messages.append(server.recv(4096).decode())
        except TimeoutError:
            pass
    finally:
        proc.kill()
        server.close()
    log = err.decode()
    assert messages[0] == "READY=1\nSTATUS=ready; camera connected", log[-2000:]
    assert "WATCHDOG=1" in messages
    assert messages[-1] == "STOPPING=1"
    assert proc.returncode == 128 + signal.SIGTERM
    assert "/dev/i2c-9" in log and "running without a screen" in log
