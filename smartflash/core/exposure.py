"""The light budget in physical units: LED candela -> lux on the object -> exposure.

Pure arithmetic shared by `smartflash exposure`, `doctor` and the capture's exposure check
(hardware/light-budget.md works the same numbers by hand):

- Inverse-square law: a source of luminous intensity I (cd) at d metres gives the illuminance
  E = I cos(incidence) / d^2 lux on a surface (Hecht, "Optics", ch. 3; CIE S 017 17-21-013).
- A Lambertian surface of reflectance R under E lux has the luminance L = R E / pi cd/m^2.
- Image-plane exposure through a lens at f-number N for t seconds: H = q L t / N^2 lux s,
  with q = (pi / 4) T v cos^4(theta) ~ 0.65 on the axis (lens transmittance T ~ 0.9,
  vignetting v ~ 0.98; ISO 12232:2019 annex, ISO 2720:1974).
- ISO 12232 saturation-based speed: at ISO S the output saturates at H_sat = 78 / S lux s.

So a white object fills the fraction f = H / H_sat = q R E t S / (78 pi N^2) of full scale:
R = 0.9, f/8, ISO 100, 1/60 s and f = 0.75 need E ~ 12,000 lux.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Q_LENS = 0.65                  # q of ISO 12232 / ISO 2720 on the lens axis
ISO_SATURATION_LUX_S = 78.0    # H_sat * S of the saturation-based speed (ISO 12232)


def parse_seconds(text: str) -> float | None:
    """An exposure time in seconds from a camera's spelling ("1/60", "0.0100s", '30"', "2.5").

    None for what is not a time ("bulb", "auto", "").
    """
    value = text.strip().lower().rstrip('s"').strip()
    try:
        if "/" in value:
            numerator, denominator = value.split("/", 1)
            seconds = float(numerator) / float(denominator)
        else:
            seconds = float(value)
    except (ValueError, ZeroDivisionError):
        return None
    return seconds if seconds > 0 and math.isfinite(seconds) else None


def shutter_text(seconds: float) -> str:
    """A time as a photographer writes it: "1/30 s" below a third of a second, "0.75 s" or
    "2.5 s" above ("0 s" for none)."""
    if seconds <= 0:
        return "0 s"
    if seconds < 1.0 / 3.0:
        return f"1/{1.0 / seconds:.0f} s"
    return f"{seconds:.2g} s"


def illuminance_lux(intensity_cd: float, distance_mm: float, cos_incidence: float = 1.0) -> float:
    """E = I cos(incidence) / d^2 (lux) of a point source of `intensity_cd` at `distance_mm`."""
    if distance_mm <= 0:
        raise ValueError(f"distance must be positive, got {distance_mm} mm")
    return intensity_cd * max(cos_incidence, 0.0) / (distance_mm * 1e-3) ** 2


def lambertian_luminance(reflectance: float, illuminance: float) -> float:
    """L = R E / pi (cd/m^2) of a matte surface of `reflectance` under `illuminance` lux."""
    return reflectance * illuminance / math.pi


def saturation_luminance(aperture: float, iso: float, shutter_s: float,
                         q: float = Q_LENS) -> float:
    """The scene luminance (cd/m^2) that just fills full scale: 78 N^2 / (q S t)."""
    if aperture <= 0 or iso <= 0 or shutter_s <= 0:
        raise ValueError(f"need aperture, ISO and shutter > 0, got f/{aperture}, ISO {iso}, "
                         f"{shutter_s} s")
    return ISO_SATURATION_LUX_S * aperture ** 2 / (q * iso * shutter_s)


def full_scale_fraction(luminance: float, aperture: float, iso: float, shutter_s: float) -> float:
    """H / H_sat of a scene of `luminance` cd/m^2 (1 = saturation; not clipped)."""
    return luminance / saturation_luminance(aperture, iso, shutter_s)


def shutter_for(fraction: float, luminance: float, aperture: float, iso: float) -> float:
    """The shutter time (s) that puts a scene of `luminance` at `fraction` of full scale."""
    if luminance <= 0:
        return math.inf
    return fraction * saturation_luminance(aperture, iso, 1.0) / luminance


@dataclass(frozen=True)
class SensorSpec:
    """A camera sensor's noise figures: electrons at full scale at its base ISO (the full
    well: at ISO S the full scale holds full_well * base_iso / S electrons), read noise, and
    the pixel pitch. Defaults: the Canon EOS 1200D (4.3 um pixels), as the twin models it."""

    full_well_e: float = 25000.0
    read_noise_e: float = 3.0
    base_iso: float = 100.0
    pixel_um: float = 4.3

    def electrons(self, fraction: float, iso: float) -> float:
        """Signal electrons of a pixel at `fraction` of full scale at `iso`."""
        return fraction * self.full_well_e * self.base_iso / max(iso, self.base_iso)

    @property
    def electrons_per_lux_s(self) -> float:
        """Electrons per lux s of image-plane exposure (full well at H_sat of the base ISO);
        divided by the pixel area it is the sensor's responsivity per um^2."""
        return self.full_well_e * self.base_iso / ISO_SATURATION_LUX_S


CANON_1200D = SensorSpec()


@dataclass(frozen=True)
class LightBudget:
    """What one LED does to a frontal white object on the ring's axis, and the exposure."""

    distance_mm: float        # camera (optical centre) to object
    led_distance_mm: float    # LED to object
    intensity_cd: float
    led_lux: float            # illuminance from one LED
    room_lux: float
    reflectance: float
    aperture: float
    iso: float
    shutter_s: float | None   # the configured shutter (None: the camera's own)
    fraction: float | None    # the object's level at that shutter (0-1, may exceed 1)
    needed_s: float           # shutter for `target` of full scale
    target: float
    noise_pct: float | None   # noise of (LED - ambient) per pixel, % of its signal

    @property
    def led_to_room(self) -> float:
        return self.led_lux / self.room_lux if self.room_lux > 0 else math.inf

    def line(self) -> str:
        """One line: what the shutter gives, what the target needs, LED over room, noise."""
        head = (f"white R {self.reflectance:.2f} at {self.distance_mm:.0f} mm: "
                f"{self.led_lux:.0f} lux from one {self.intensity_cd:g} cd LED at "
                f"{self.led_distance_mm:.0f} mm")
        if self.fraction is not None and self.shutter_s is not None:
            digits = 2 if self.fraction >= 0.1 else 3
            head += (f"; {shutter_text(self.shutter_s)} at f/{self.aperture:g} ISO "
                     f"{self.iso:g} puts it at {self.fraction:.{digits}f} of full scale")
            if self.fraction >= 1.0:
                head += " (saturated)"
        head += f"; {self.target:.2f} needs {shutter_text(self.needed_s)}"
        ratio = ("no room light" if math.isinf(self.led_to_room)
                 else f"LED light {self.led_to_room:.{1 if self.led_to_room < 10 else 0}f}x "
                      f"the room's {self.room_lux:g} lux")
        noise = "" if self.noise_pct is None else f"; noise {self.noise_pct:.1f} % per pixel"
        return f"{head}; {ratio}{noise}"


def light_budget(intensity_cd: float, *, distance_mm: float, ring_radius_mm: float,
                 ring_offset_mm: float, aperture: float, iso: float,
                 shutter_s: float | None = None, reflectance: float = 0.9,
                 room_lux: float = 20.0, target: float = 0.75,
                 sensor: SensorSpec = CANON_1200D) -> LightBudget:
    """The budget of one LED of the ring lighting a frontal object at `distance_mm` on the
    camera's axis (the LED aimed at it), and the shutter that reaches `target` of full scale.

    Noise is that of (LED frame - ambient frame) at the configured shutter (or at the needed
    one): shot noise of the LED and twice the room's electrons, and read noise twice.
    """
    if distance_mm <= ring_offset_mm:
        raise ValueError(f"the object ({distance_mm:g} mm) must lie beyond the ring "
                         f"({ring_offset_mm:g} mm in front of the lens)")
    if not 0 < reflectance <= 1:
        raise ValueError(f"reflectance must be in (0, 1], got {reflectance}")
    along = distance_mm - ring_offset_mm
    led_distance = math.hypot(ring_radius_mm, along)
    led_lux = illuminance_lux(intensity_cd, led_distance, along / led_distance)
    led_l = lambertian_luminance(reflectance, led_lux)
    room_l = lambertian_luminance(reflectance, room_lux)
    needed = shutter_for(target, led_l, aperture, iso)
    fraction = (None if shutter_s is None
                else full_scale_fraction(led_l, aperture, iso, shutter_s))
    t = shutter_s if shutter_s is not None else needed
    noise = None
    if math.isfinite(t):
        led_e = sensor.electrons(full_scale_fraction(led_l, aperture, iso, t), iso)
        room_e = sensor.electrons(full_scale_fraction(room_l, aperture, iso, t), iso)
        if led_e > 0:
            sigma = math.sqrt(led_e + 2.0 * room_e + 2.0 * sensor.read_noise_e ** 2)
            noise = 100.0 * sigma / led_e
    return LightBudget(distance_mm, led_distance, intensity_cd, led_lux, room_lux, reflectance,
                       aperture, iso, shutter_s, fraction, needed, target, noise)
