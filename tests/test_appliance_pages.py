"""OLED pages on luma's dummy device: the text drawn, the bar, the thumbnail; a failing display."""

from __future__ import annotations

import numpy as np
import pytest
from luma.core.device import dummy
from PIL import Image, ImageDraw

from smartflash.appliance import pages
from smartflash.appliance.display import Display


def shown(page: pages.Page) -> Image.Image:
    """What luma's dummy device holds after displaying `page`."""
    device = dummy(width=128, height=64, mode="1")
    device.display(page.image)
    return device.image


def row_matches(image: Image.Image, row: int, text: str, x: int = 1) -> bool:
    """True when body row `row` of `image` shows exactly `text` drawn in the page font (the
    glyph cell is 11 px on a 10 px pitch, so the compared band starts one pixel down)."""
    y = pages.body_row_y(row)
    box = (max(0, x - 1), y + 1, 128, y + pages.ROW_H + 1)
    expected = Image.new("1", (128, 64), 0)
    ImageDraw.Draw(expected).text((x, y), text, font=pages.FONT, fill=1)
    return image.crop(box).tobytes() == expected.crop(box).tobytes()


def title_matches(image: Image.Image, text: str) -> bool:
    expected = Image.new("1", (128, 64), 0)
    draw = ImageDraw.Draw(expected)
    draw.rectangle((0, 0, 127, pages.TITLE_H - 1), fill=1)
    draw.text((1, 0), text, font=pages.FONT, fill=0)
    box = (0, 0, 128, pages.TITLE_H)
    return image.crop(box).tobytes() == expected.crop(box).tobytes()


def lit(image: Image.Image, box: tuple[int, int, int, int]) -> int:
    return int(np.count_nonzero(np.asarray(image.crop(box))))


def test_ready_page_shows_every_status_line():
    info = pages.ReadyInfo(calibration_age_s=3 * 3600, sessions=4, unexported=1,
                           free_bytes=12_300_000_000, camera="connected", stick=True)
    image = shown(pages.ready_page(info))
    assert title_matches(image, "READY")
    assert row_matches(image, 0, "Calib: 3 h old")
    assert row_matches(image, 1, "To export: 1/4")
    assert row_matches(image, 2, "Free: 12.3 GB")
    assert row_matches(image, 3, "Camera: connected")
    assert row_matches(image, 4, "Stick: present")
    assert not row_matches(image, 4, "Stick: none")


def test_ready_page_without_calibration_or_stick():
    info = pages.ReadyInfo(None, 0, 0, None, "in use by app", False)
    page = pages.ready_page(info)
    image = shown(page)
    assert row_matches(image, 0, "Calib: none")
    assert row_matches(image, 2, "Free: ?")
    assert row_matches(image, 4, "Stick: none")
    assert "Camera: in use by app" in page.lines


@pytest.mark.parametrize(("age_s", "row"), [(3 * 3600, "Calib: 3h no gains"),
                                             (25 * 60, "Calib: 25min no gains")])
def test_ready_page_says_when_the_gains_were_not_measured(age_s, row):
    image = shown(pages.ready_page(pages.ReadyInfo(age_s, 1, 0, 10**9, "connected", False,
                                                   gains_measured=False)))
    assert row_matches(image, 0, row)
    measured = shown(pages.ready_page(pages.ReadyInfo(age_s, 1, 0, 10**9, "connected", False,
                                                      gains_measured=True)))
    assert row_matches(measured, 0, f"Calib: {pages.format_age(age_s)} old")


def test_gain_guide_page_says_how_to_lay_the_card_and_how_to_skip():
    page = pages.gain_guide_page()
    image = shown(page)
    assert title_matches(image, "CALIBRATE gains")
    assert row_matches(image, 0, "Lay the board flat,")
    assert row_matches(image, 2, "the white card, then")
    assert row_matches(image, 3, "press SHUTTER.")
    assert row_matches(image, 4, "Hold MODE: skip")


@pytest.mark.parametrize("fraction", [0.0, 0.1, 0.37, 0.5, 0.9, 1.0])
def test_progress_bar_width_is_proportional(fraction):
    page = pages.progress_page("EXPORTING", fraction, ["1.0 of 2.0 MB", "about 3 s left"])
    image = shown(page)
    x0, y0, x1, y1 = pages.BAR
    inner_row = np.asarray(image)[(y0 + y1) // 2, x0 + 2:x1 - 1]
    inner = x1 - x0 - 3
    assert inner_row.sum() == round(inner * fraction)
    assert row_matches(image, 0, "1.0 of 2.0 MB")
    assert row_matches(image, 1, "about 3 s left")
    assert f"{fraction * 100:.0f}%" in page.lines
    outline = np.asarray(image)[y0, x0:x1 + 1]
    assert outline.all()


def test_progress_fraction_is_clamped():
    assert pages.progress_page("X", 1.7, []).lines[-1] == "100%"
    assert pages.progress_page("X", -1, []).lines[-1] == "0%"


def sphere_normals(h: int = 60, w: int = 90) -> np.ndarray:
    y, x = np.mgrid[0:h, 0:w]
    u, v = (x - w / 2) / (h / 2.2), -(y - h / 2) / (h / 2.2)
    r2 = u * u + v * v
    inside = r2 < 1
    normal = np.zeros((h, w, 3), np.float32)
    normal[inside] = np.stack([u, v, np.sqrt(np.clip(1 - r2, 0, 1))], -1)[inside]
    return normal


def test_result_page_has_a_dithered_thumbnail_and_figures():
    normal = sphere_normals()
    page = pages.result_page("RESULT 02:40:04", normal, ["98% solved", "fit err 1.2%"])
    image = shown(page)
    x0, y0, x1, y1 = pages.THUMB
    thumb = np.asarray(image.crop((x0, y0, x1, y1)))
    assert thumb.any(), "thumbnail is blank"
    # dithered, not thresholded: the sphere's limb is darker than its lit upper-left part
    rows, cols = np.nonzero(thumb)
    assert 0.05 < thumb.mean() < 0.7
    upper_left = thumb[:thumb.shape[0] // 2, :thumb.shape[1] // 2].mean()
    lower_right = thumb[thumb.shape[0] // 2:, thumb.shape[1] // 2:].mean()
    assert upper_left > lower_right
    # the background (n = 0) stays black: corners of the thumbnail box are unlit
    assert not thumb[:3, :3].any() and not thumb[-3:, -3:].any()
    assert row_matches(image, 0, "98% solved", x=x1 + 2)
    assert row_matches(image, 1, "fit err 1.2%", x=x1 + 2)
    assert lit(image, (x1 + 2, pages.body_row_y(3), 128, 64)) == 0


def test_guide_page_names_the_pose():
    page = pages.guide_page(2, 6)
    image = shown(page)
    assert title_matches(image, "CALIBRATE pose 2/6")
    assert row_matches(image, 0, "Tilt the mirror so")
    assert row_matches(image, 2, "then press SHUTTER.")


def test_error_page_wraps_the_message_and_says_what_to_do():
    page = pages.error_page("Another program holds the camera.", "Close it; hold MODE")
    image = shown(page)
    assert title_matches(image, "ERROR")
    assert row_matches(image, 0, "Another program holds")
    assert row_matches(image, 1, "the camera.")
    assert row_matches(image, 4, "Close it; hold MODE")


def test_long_text_wraps_and_is_never_cut():
    page = pages.text_page("T", ["x" * 40])
    assert page.lines[1:] == ["x" * 21, "x" * 19]
    assert not any(line.endswith("~") for line in page.lines)


def test_toast_inverts_the_bottom_strip():
    base = pages.text_page("READY", ["a", "b", "c", "d", "e"])
    toasted = pages.with_toast(base, "Busy solving")
    image = np.asarray(shown(toasted))
    strip = image[64 - pages.ROW_H - 1:, :]
    assert strip.mean() > 0.6          # mostly lit: inverted background
    assert "Busy solving" in toasted.lines
    assert np.asarray(base.image)[63, :].sum() == 0   # the original page is untouched


class FlakyDevice:
    """A luma-like device whose I2C writes fail while `broken`."""

    def __init__(self) -> None:
        self.broken = False
        self.frames: list[bytes] = []

    def display(self, image: Image.Image) -> None:
        if self.broken:
            raise OSError(121, "Remote I/O error")
        self.frames.append(image.tobytes())


def test_display_survives_i2c_errors_and_recovers(caplog):
    device = FlakyDevice()
    display = Display(device)
    first = pages.text_page("A", []).image
    second = pages.text_page("B", []).image
    assert display.show(first)
    assert display.show(first)                 # identical frame: not sent again
    assert len(device.frames) == 1
    device.broken = True
    assert not display.show(second)
    assert not display.show(second)
    assert not display.ok and "Remote I/O" in display.error
    assert sum("OLED failed" in r.message for r in caplog.records) == 1   # logged once
    device.broken = False
    assert display.show(second)
    assert display.ok and len(device.frames) == 2


def test_display_reopens_an_unplugged_screen():
    now = [0.0]
    device = FlakyDevice()
    device.broken = True
    opened = []

    def reopen():
        opened.append(True)
        return FlakyDevice()

    display = Display(device, reopen=reopen, retry_s=5.0, clock=lambda: now[0])
    image = pages.text_page("A", []).image
    assert not display.show(image)
    now[0] = 2.0
    assert not display.show(image) and not opened      # too soon to retry
    now[0] = 6.0
    assert display.show(image) and opened and display.ok


def test_no_display_at_all_is_not_an_error_for_the_caller():
    display = Display(None)
    assert display.show(pages.text_page("A", []).image) is False


def test_an_absent_oled_is_a_clear_error():
    from smartflash.core.config import OledConfig
    from smartflash.rig.oled import OledError, build_oled

    with pytest.raises(OledError, match="/dev/i2c-9 address 0x3c"):
        build_oled(OledConfig(driver="sh1106", i2c_port=9, i2c_address=0x3C, rotate=0))
    with pytest.raises(OledError, match="unknown OLED driver"):
        build_oled(OledConfig(driver="ssd1351", i2c_port=1, i2c_address=0x3C, rotate=0))


@pytest.mark.parametrize("driver", ["ssd1306", "sh1106"])
def test_oled_devices_are_built_from_the_config(driver):
    from luma.core.interface.serial import noop

    from smartflash.core.config import OledConfig
    from smartflash.rig.oled import build_oled

    device = build_oled(OledConfig(driver=driver, i2c_port=1, i2c_address=0x3C, rotate=2),
                        serial=noop())
    assert type(device).__name__ == driver
    assert device.size == (128, 64) and device.rotate == 2 and device.persist
    device.display(pages.text_page("READY", []).image)


def test_beam_pages_list_every_led_aim_mu_and_gain_with_the_fit_residual(tmp_path):
    from smartflash.appliance.locate import beam_info
    from smartflash.core.rigfile import Led, Rig, save_rig

    leds = [Led(np.array([0.0, -45.0, 45.0]), gain=1.0 + 0.01 * k, axis=np.array([0, 0, 1.0]),
                mu=3.4 + 0.1 * k, extra={"aim_offset_deg": [1.5 - k, 0.25 * k],
                                         "beam_residual": 0.004 + 0.001 * k})
            for k in range(8)]
    path = save_rig(tmp_path / "calib.json", Rig(np.eye(3), np.zeros(5), leds,
                                                 extra={"beams": {"flat_field": False}}))
    summary, first, second = pages.beam_pages(beam_info(path))
    assert title_matches(shown(summary), "LED BEAMS")
    assert row_matches(shown(summary), 1, "fit error 1.1%")      # the worst LED's residual
    assert row_matches(shown(summary), 2, "width 3.4-4.1")
    assert row_matches(shown(summary), 3, "brightness 1.00-1.07")
    assert title_matches(shown(first), "LED BEAMS 1/2")
    assert row_matches(shown(first), 0, "# aim R/D   wide gain")
    assert row_matches(shown(first), 1, "0 +1.5 +0.0  3.4 1.00")
    assert row_matches(shown(second), 4, "7 -5.5 +1.8  4.1 1.07")
    assert all(len(line) <= pages.CHARS for line in first.lines + second.lines)
    # assumed beams (no white card) say so instead of showing numbers that were not measured
    rig = Rig(np.eye(3), np.zeros(5), leds, extra={"emission": {"assumed": True}})
    (assumed,) = pages.beam_pages(beam_info(save_rig(tmp_path / "nominal.json", rig)))
    assert assumed.lines[0] == "BEAMS assumed" and "width 3.4 (datasheet)" in assumed.lines
    assert beam_info(tmp_path / "missing.json") is None
