"""Putting Smart Flash on a Raspberry Pi: firmware fragment, installer, self-check (doctor).

Sits above the other layers (it may import core and rig; nothing imports it but the CLI) and
uses only the standard library at import time, so the installer runs on a fresh Pi OS with
the system `python3` before any virtual environment exists.
"""
