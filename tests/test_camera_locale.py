"""The camera adapter runs libgphoto2 in the C locale, whose labels it understands."""

from __future__ import annotations

import os
import sys

from gphoto_double import GPhotoDouble

from smartflash.rig.camera import GPhotoCamera
from smartflash.rig.camera_locale import pin_c_locale


def test_pin_sets_c_where_unset_and_warns_for_another_locale() -> None:
    env = {"LANG": "es_ES.UTF-8"}
    assert pin_c_locale(env) is None and env["LC_ALL"] == "C"
    assert pin_c_locale({"LC_ALL": "C.UTF-8"}) is None
    env = {"LC_ALL": "it_IT.UTF-8"}
    warning = pin_c_locale(env)
    assert env["LC_ALL"] == "it_IT.UTF-8"          # an explicit choice is kept, and named
    assert warning is not None and "LC_ALL=it_IT.UTF-8" in warning and "LC_ALL=C" in warning


def test_open_pins_the_locale_before_importing_gphoto2(monkeypatch) -> None:
    seen: dict[str, str | None] = {}

    class Recording(GPhotoDouble):
        def __getattribute__(self, name: str):   # the module's first use, at import
            seen.setdefault("LC_ALL", os.environ.get("LC_ALL"))
            return super().__getattribute__(name)

    monkeypatch.delenv("LC_ALL", raising=False)
    monkeypatch.setitem(sys.modules, "gphoto2", Recording("nikon_z50ii.txt"))
    camera = GPhotoCamera()
    camera.open()
    assert seen["LC_ALL"] == "C" and camera.summary()["model"] == "Z50_2"
    camera.close()
