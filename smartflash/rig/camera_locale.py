"""Keep libgphoto2's labels and choices in English: the C locale, set before gphoto2 loads.

libgphoto2 translates its widget labels and many choices through gettext in the process's
message locale: under a Spanish locale "Internal RAM" reads "RAM interna", "f/5.6" reads
"f/5,6" and "Continuous Low Speed" "Velocidad Baja Continua" (public dumps in
tests/data/camera_dumps/). The adapter matches the English spellings (camera_choices.py), so
the appliance pins the C locale twice: its systemd unit sets `LANG=C` and `LC_ALL=C`, and the
adapter calls `pin_c_locale()` before the first `import gphoto2`, for runs outside the unit.
gettext ignores `LANGUAGE` in the C locale (GNU gettext manual, "The LANGUAGE variable").
"""

from __future__ import annotations

import logging
import os
from collections.abc import MutableMapping

log = logging.getLogger(__name__)

C_LOCALES = ("C", "POSIX", "C.UTF-8", "C.utf8")


def pin_c_locale(environ: MutableMapping[str, str] | None = None) -> str | None:
    """Set LC_ALL=C unless it is set; a warning (also returned) when it names another
    locale, whose translated labels the adapter may not understand."""
    env = os.environ if environ is None else environ
    current = env.get("LC_ALL")
    if not current:
        env["LC_ALL"] = "C"
        return None
    if current in C_LOCALES:
        return None
    warning = (f"LC_ALL={current}: libgphoto2 will label the camera's settings in that "
               "language, which the camera adapter may not understand; run with LC_ALL=C "
               "(the smartflash service does)")
    log.warning("%s", warning)
    return warning
