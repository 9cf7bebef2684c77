#!/bin/sh
# Smart Flash installer for Raspberry Pi OS (Bookworm or later, Pi 4 and Pi 5).
#
#   sudo ./firmware/install.sh              install or update (safe to run again)
#   sudo ./firmware/install.sh --uninstall  remove units, udev rule, firmware block
#   ./firmware/install.sh --help            all options
#
# Runs the installer with the system python3 (standard library only), straight from this
# checkout: it installs the OS packages, creates the service user and the venv, pip-installs
# this checkout into it, lays out units, udev rule, LED-off script and firmware fragment, and
# enables the service. See smartflash/deploy/installer.py.
set -eu
top=$(cd "$(dirname "$0")/.." && pwd)
if ! command -v python3 >/dev/null 2>&1; then
    echo "install.sh: python3 not found; Raspberry Pi OS ships it: sudo apt install python3" >&2
    exit 1
fi
cd "$top"
exec python3 -m smartflash.deploy --source "$top" "$@"
