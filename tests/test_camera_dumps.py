"""The gphoto2 adapter on real cameras' configurations: every dump in tests/data/camera_dumps/.

Each dump is an excerpt of `gphoto2 --list-all-config` quoted in a public thread (the header
names it); `gphoto_double` builds a python-gphoto2 stand-in from it whose widgets accept any
string and whose camera refuses what it does not offer. Every camera either takes the
appliance's settings with the right choices (asserted below, choice by choice) or gets one
CameraSettingError line naming the setting and what to do on the camera; nothing else escapes.
"""

from __future__ import annotations

import contextlib
from typing import Any

import pytest
from gphoto_double import (
    GP_WIDGET_MENU,
    GP_WIDGET_RADIO,
    GP_WIDGET_RANGE,
    GP_WIDGET_TEXT,
    GPhotoDouble,
    Widget,
    WiredReleaseDouble,
    dump_names,
    load_dump,
    parse_dump,
)

from smartflash.core.config import load_config
from smartflash.rig import camera_widgets as cw
from smartflash.rig.assembly import camera_settings
from smartflash.rig.burst import _frame_stems
from smartflash.rig.camera import GPhotoCamera
from smartflash.rig.camera_api import CameraError, CameraSettingError, CameraSettings
from smartflash.rig.camera_choices import (
    focus_kind,
    match_continuous,
    match_image_format,
    read_format,
)

APPLIANCE = camera_settings(load_config(None))


def open_camera(name: str, **kw: Any) -> tuple[GPhotoCamera, Any]:
    gp = GPhotoDouble(name)
    camera = GPhotoCamera(gphoto=gp, pair_wait_s=0.02, **kw)
    camera.open()
    return camera, gp.camera


# What each camera is sent for the appliance's settings (raw+jpeg, 1/25, ISO 100, f/5.6,
# Daylight, manual focus) and for image_format "jpeg"; an error names its setting.
EXPECTED: dict[str, dict[str, Any]] = {
    "canon_eos_600d.txt": {"raw+jpeg": [("aperture", "5.6")], "jpeg": [("aperture", "5.6")]},
    "canon_eos_m100.txt": {"raw+jpeg": [], "jpeg": []},
    "canon_powershot_sx60hs.txt": {"raw+jpeg": [], "jpeg": []},     # capture target already RAM
    "canon_eos_r5m2.txt": {"raw+jpeg": [("iso", "100"), ("whitebalance", "Daylight")],
                           "jpeg": [("iso", "100"), ("whitebalance", "Daylight")]},
    "nikon_d3200.txt": {"raw+jpeg": [], "jpeg": []},
    "nikon_d500.txt": {"raw+jpeg": [("imagequality", "NEF+Fine")],
                       "jpeg": [("imagequality", "JPEG Fine")]},
    "nikon_z50ii.txt": {"raw+jpeg": [("iso", "100"), ("autofocus", "Off")],
                        "jpeg": [("iso", "100"), ("autofocus", "Off")]},
    "nikon_z6_435.txt": {"raw+jpeg": "focus mode", "jpeg": "focus mode"},
    "nikon_z6iii.txt": {"raw+jpeg": [("imagequality", "NEF+Fine")],
                        "jpeg": [("imagequality", "JPEG Fine")]},
    "sony_a7r2.txt": {"raw+jpeg": [("imagequality", "RAW+JPEG"), ("f-number", 5.6)],
                      "jpeg": [("imagequality", "Extra Fine"), ("f-number", 5.6)]},
    "sony_a7s_fr.txt": {"raw+jpeg": [("shutterspeed", "1/25")],
                        "jpeg": [("shutterspeed", "1/25")]},
    "sony_es_tahoma2d_1692.txt": {"raw+jpeg": [("f-number", "f/5,6"), ("focusmode", "Manual")],
                                  "jpeg": "image format"},
    # PTP FocusMode 0x500A reads 2 (Automatic), read-only: refused
    "sony_libgphoto2_685.txt": {"raw+jpeg": "focus mode (500a) is '2'",
                                "jpeg": "focus mode (500a) is '2'"},
}


def test_every_dump_has_a_source_and_an_expectation() -> None:
    names = dump_names()
    assert len(names) >= 10 and set(names) == set(EXPECTED)
    for name in names:
        dump = load_dump(name)
        assert "github.com/" in dump.source and "#" in dump.source, name
        assert dump.camera and dump.tree.count_children() > 0, name


@pytest.mark.parametrize("fmt", ["raw+jpeg", "jpeg"])
@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_each_camera_takes_the_right_choices_or_names_the_setting(name: str, fmt: str) -> None:
    camera, double = open_camera(name)
    expected = EXPECTED[name][fmt]
    settings = CameraSettings(**{**APPLIANCE.__dict__, "image_format": fmt})
    if isinstance(expected, str):
        with pytest.raises(CameraSettingError) as caught:
            camera.configure(settings)
        message = str(caught.value)
        assert expected in message and "\n" not in message
        assert "on the camera" in message or "switch the lens to MF" in message
        return
    warnings = camera.configure(settings)
    assert double.sent == expected
    assert all("\n" not in w for w in warnings)


@pytest.mark.parametrize("mode", ["trigger", "capture"])
@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_each_camera_captures_the_files_of_its_format(name: str, mode: str) -> None:
    """After configure (errors aside), one capture returns every file of one exposure: two
    for RAW+JPEG, paired however the camera names them, triggered or blocking."""
    camera, double = open_camera(name, capture_mode=mode)
    with contextlib.suppress(CameraSettingError):
        camera.configure(APPLIANCE)
    files = camera.capture()
    fmt = camera.summary()["settings"]["image_format"]
    pair = fmt is not None and read_format(fmt).kind == "raw+jpeg"
    assert len(files) == (2 if pair else 1), (name, fmt, files)
    assert len(_frame_stems(files)) == 1
    for item in files:
        assert camera.download(item) == double.files[item.name]
        camera.delete(item)
    assert double.files == {}


def test_the_sony_fnumber_range_is_set_by_number() -> None:
    camera, double = open_camera("sony_a7r2.txt")
    assert camera.configure(CameraSettings(aperture="f/8")) == []
    assert double.value("f-number") == 8.0
    warning = camera.configure(CameraSettings(aperture="1000"))
    assert len(warning) == 1 and "outside the camera's range 0 .. 655.35" in warning[0]


def test_a_localised_tree_still_works_where_it_can_and_names_the_setting_where_not() -> None:
    camera, double = open_camera("sony_es_tahoma2d_1692.txt")
    camera.configure(CameraSettings(aperture="5.6", focus="manual"))
    assert double.sent == [("f-number", "f/5,6"), ("focusmode", "Manual")]   # decimal comma
    with pytest.raises(CameraSettingError, match=r"^camera's image format for 'raw'.*Crudo.*"
                                                 r"run it with LC_ALL=C"):
        camera.configure(CameraSettings(image_format="raw"))


def test_the_sony_a7s_shutter_without_choices_is_sent_as_asked() -> None:
    camera, double = open_camera("sony_a7s_fr.txt")
    assert camera.capture_deadline_s() == pytest.approx(2 * 30.0 + 10.0)   # "300/10" is 30 s
    assert camera.configure(CameraSettings(shutter_speed="1/25")) == []
    assert double.value("shutterspeed") == "1/25"
    assert camera.capture_deadline_s() == pytest.approx(2 / 25 + 10.0)


def test_white_balance_auto_becomes_daylight_and_a_fixed_one_stays() -> None:
    camera, double = open_camera("canon_eos_r5m2.txt")
    camera.configure(CameraSettings(white_balance="daylight"))
    assert double.value("whitebalance") == "Daylight"
    double.dump.tree.get_child_by_name("whitebalance").value = "Tungsten"
    double.sent.clear()
    camera.configure(CameraSettings(white_balance="daylight"))
    assert double.sent == [] and double.value("whitebalance") == "Tungsten"
    double.dump.tree.get_child_by_name("whitebalance").value = "AWB White"
    double.dump.tree.get_child_by_name("whitebalance").readonly = True
    with pytest.raises(CameraSettingError, match=r"white balance \(whitebalance\) is 'AWB "
                                                 r"White'.*read-only.*set it to Daylight"):
        camera.configure(CameraSettings(white_balance="daylight"))


def test_focus_read_only_autofocus_is_refused_with_how_to_switch_to_mf() -> None:
    camera, double = open_camera("nikon_z6_435.txt")
    with pytest.raises(CameraSettingError) as caught:
        camera.configure(CameraSettings(focus="manual"))
    assert str(caught.value).startswith("camera's focus mode (focusmode) is 'AF-C'")
    assert "switch the lens to MF" in str(caught.value)
    assert caught.value.page_text() == "Camera in AF: switch lens to MF"
    assert double.sent == [("autofocus", "Off")]      # Nikon's AF-before-capture switched off


def test_focus_manual_passes_and_unknown_warns_with_a_notice() -> None:
    camera, _ = open_camera("nikon_d3200.txt")            # read-only, but Manual
    assert camera.configure(CameraSettings(focus="manual")) == [] and camera.notices == []
    camera, _ = open_camera("canon_eos_600d.txt")         # no focus widget in the dump
    warnings = camera.configure(CameraSettings(focus="manual"))
    assert len(warnings) == 1 and "does not report its focus mode" in warnings[0]
    assert "switch the lens to MF" in warnings[0] and camera.notices == ["Check the lens is on MF"]


def test_an_entry_level_eos_in_single_drive_never_bursts_on_the_wired_release() -> None:
    """The 600D lists `Current: Single / Choice: 0 Single`: the drive is set on the camera.
    The adapter says so, reports no burst (the cycle shoots single frames), and refuses to
    hold the wired release, which in Single drive would shoot one frame."""
    gp = GPhotoDouble("canon_eos_600d.txt")
    release = WiredReleaseDouble(gp.camera)
    camera = GPhotoCamera(gphoto=gp, wired_release=release)
    camera.open()
    camera.configure(CameraSettings(aperture="8"))
    assert camera.notices == ["Single drive: set continuous drive on the camera for the fast "
                              "cycle"]
    assert camera.supports_burst() is False
    with pytest.raises(CameraError, match=r"drive mode reads 'Single' and cannot be set to "
                                          r"continuous over USB: set continuous drive on the "
                                          r"camera"):
        camera.start_burst()
    assert release.presses == 0 and gp.camera.events == []


def test_a_nikon_bursts_on_the_wired_release_in_continuous_low_and_pairs_its_files() -> None:
    gp = GPhotoDouble("nikon_d500.txt", burst_frames=3)
    release = WiredReleaseDouble(gp.camera)
    camera = GPhotoCamera(gphoto=gp, wired_release=release, pair_wait_s=0.02)
    camera.open()
    camera.configure(CameraSettings(image_format="raw+jpeg"))
    assert camera.supports_burst()
    camera.start_burst()
    assert release.presses == 1 and gp.camera.value("capturemode") == "Continuous Low Speed"
    camera.stop_burst()
    assert gp.camera.value("capturemode") == "Single Shot" and not release.pressed
    files = camera.burst_files(3, timeout_s=1.0)
    assert [f.name for f in files] == [f"capt{k:04d}.{e}" for k, e in
                                      enumerate(["nef", "jpg"] * 3)]
    frames = _frame_stems(files)
    assert [[f.name for f in frame] for frame in frames] == [
        ["capt0000.nef", "capt0001.jpg"], ["capt0002.nef", "capt0003.jpg"],
        ["capt0004.nef", "capt0005.jpg"]]


@pytest.mark.parametrize(("choices", "chosen"), [
    (["Single"], None),                                                        # EOS 600D
    (load_dump("nikon_d500.txt").tree.get_child_by_name("capturemode").choices,
     "Continuous Low Speed"),
    (load_dump("sony_es_tahoma2d_1692.txt").tree.get_child_by_name("capturemode").choices,
     "Burst"),
])
def test_the_continuous_drive_of_real_lists(choices: list[str], chosen: str | None) -> None:
    assert match_continuous(choices) == chosen


@pytest.mark.parametrize(("wanted", "choices", "chosen"), [
    ("jpeg", ["Standard", "Fine", "Extra Fine", "RAW", "RAW+JPEG"], "Extra Fine"),
    ("raw+jpeg", ["RAW+JPEG (Std)", "RAW+JPEG (Fine)", "RAW+JPEG (X.Fine)", "RAW"],
     "RAW+JPEG (X.Fine)"),
    ("jpeg", ["Small Fine JPEG", "Large Normal JPEG", "Large Fine JPEG"], "Large Fine JPEG"),
    ("raw+jpeg", ["sRAW + Large Fine JPEG", "RAW + Small Fine JPEG", "RAW + Large Normal JPEG",
                  "RAW + Large Fine JPEG"], "RAW + Large Fine JPEG"),
    ("raw+jpeg", ["cRAW + Large Fine JPEG", "RAW + Large Fine JPEG"], "RAW + Large Fine JPEG"),
    ("jpeg", ["JPEG Basic", "JPEG Fine", "JPEG Fine*", "JPEG Normal"], "JPEG Fine*"),
    ("raw+jpeg", ["NEF+Basic", "NEF+Fine", "NEF+Normal"], "NEF+Fine"),
    ("raw", ["JPEG Fine", "NEF (Raw)", "NEF+Fine"], "NEF (Raw)"),
])
def test_image_quality_is_picked_by_its_meaning(wanted: str, choices: list[str],
                                                chosen: str) -> None:
    assert match_image_format(wanted, choices) == chosen
    assert match_image_format(wanted, list(reversed(choices))) == chosen   # order is no hint


def _widget_camera(widget: Widget) -> tuple[Any, Any]:
    """A one-widget tree behind a double (for offers no public dump shows in full)."""
    tree = load_dump("canon_eos_m100.txt").tree
    tree.children[0].children.append(widget)
    gp = GPhotoDouble(load_dump("canon_eos_m100.txt"))
    gp.camera.dump.tree = tree
    return gp, tree


@pytest.mark.parametrize(("widget", "settings", "pattern"), [
    (Widget("imageformat", "Image Format", GP_WIDGET_RADIO, "Large Normal JPEG",
            choices=["Large Normal JPEG"]), CameraSettings(image_format="jpeg"),
     r"image format for 'jpeg': its finest JPEG is 'Large Normal JPEG', below fine quality"),
    (Widget("shutterspeed", "Shutter Speed", GP_WIDGET_RADIO, "auto", choices=["auto"]),
     CameraSettings(shutter_speed="1/25"), r"shutter speed \(shutterspeed\) offers no timed "
                                            r"speed \(auto\).*set the mode dial to M"),
    (Widget("shutterspeed", "Shutter Speed", GP_WIDGET_RADIO, "auto", readonly=True),
     CameraSettings(shutter_speed="1/25"), r"set the mode dial to M"),
])
def test_what_photometry_needs_and_is_not_offered_is_one_line_saying_what_to_do(
        widget: Widget, settings: CameraSettings, pattern: str) -> None:
    gp, _ = _widget_camera(widget)
    camera = GPhotoCamera(gphoto=gp)
    camera.open()
    with pytest.raises(CameraSettingError, match=pattern) as caught:
        camera.configure(settings)
    assert "\n" not in str(caught.value) and gp.camera.sent == []


def test_a_text_shutter_takes_the_label_and_a_wrong_python_type_is_named() -> None:
    gp, tree = _widget_camera(Widget("shutterspeed", "Shutter Speed", GP_WIDGET_TEXT, "300/10"))
    camera = GPhotoCamera(gphoto=gp)
    camera.open()
    assert camera.configure(CameraSettings(shutter_speed="1/25")) == []
    assert gp.camera.value("shutterspeed") == "1/25"
    # python-gphoto2 raises TypeError for a str on a RANGE: the adapter sends a number, and a
    # TypeError from any widget surfaces as the setting's own error, never bare
    odd = Widget("iso", "ISO Speed", GP_WIDGET_MENU, "100", choices=["100", "200"])
    odd.set_value = lambda value: (_ for _ in ()).throw(TypeError("argument 2"))  # type: ignore
    tree.children[0].children.append(odd)
    with pytest.raises(CameraSettingError, match=r"^camera's ISO \(iso\) takes no '200'"):
        camera.configure(CameraSettings(iso="200"))


def test_the_double_refuses_as_the_camera_does() -> None:
    gp = GPhotoDouble("nikon_d500.txt")
    config = gp.camera.get_config()
    quality = config.get_child_by_name("imagequality")
    quality.set_value("TIFF")                         # any string is taken locally
    assert gp.camera.value("imagequality") == "NEF+Normal"   # not yet on the camera
    with pytest.raises(gp.GPhoto2Error) as caught:
        gp.camera.set_single_config("imagequality", quality)
    assert caught.value.code == -2
    fnumber = GPhotoDouble("sony_a7r2.txt").camera.get_config().get_child_by_name("f-number")
    assert fnumber.get_type() == GP_WIDGET_RANGE and fnumber.get_range() == (0.0, 655.35, 0.01)
    with pytest.raises(TypeError):
        fnumber.set_value("5.6")
    with pytest.raises(gp.GPhoto2Error):
        config.get_child_by_name("nosuchwidget")


def test_the_dump_parser_reads_types_readonly_and_ranges() -> None:
    dump = parse_dump("# source: a/b issue #1 (https://github.com/a/b/issues/1)\n"
                      "# camera: X\n/main/capturesettings/f-number\nLabel: F-Number\n"
                      "Readonly: 1\nType: RANGE\nCurrent: 3.5\nBottom: 0\nTop: 655.35\n"
                      "Step: 0.01\nEND\n/main/other/5005\nLabel: White Balance\nType: MENU\n"
                      "Current: 2\nChoice: 0 2\nChoice: 1 4\nEND\n")
    fnumber = dump.tree.get_child_by_name("f-number")
    assert (fnumber.value, fnumber.readonly, fnumber.limits) == (3.5, True, (0, 655.35, 0.01))
    assert dump.tree.get_child_by_name("5005").choices == ["2", "4"]
    with pytest.raises(ValueError, match="source"):
        parse_dump("/main/a/b\nLabel: B\nType: TEXT\nCurrent: x\nEND\n")


@pytest.mark.parametrize(("value", "kind"), [
    ("Manual", "manual"), ("MF (selection)", "manual"), ("AF-S", "auto"), ("One Shot", "auto"),
    ("AI Servo", "auto"), ("DMF", "auto"), ("Automático", "auto"), ("Unknown value 8013", None),
    ("2", None)])
def test_focus_modes_are_read_by_meaning(value: str, kind: str | None) -> None:
    assert focus_kind(value) == kind


def test_summary_records_white_balance_focus_and_drive() -> None:
    camera, _ = open_camera("sony_es_tahoma2d_1692.txt")
    summary = camera.summary()
    assert summary["focus_mode"] == "AF-A" and summary["drive_mode"] == "Single Shot"
    assert summary["white_balance"] is None and summary["model"] == "Sony (Spanish labels)"
    assert cw.BY_FIELD["aperture"].names[1] == "f-number"


def test_a_raw_jpeg_cycle_to_camera_memory_stores_each_shot_as_one_frame(tmp_path) -> None:
    """capt0000.nef + capt0001.jpg are one exposure: stored as one frame's two files."""
    from smartflash.core.session import SessionStore, read_manifest
    from smartflash.rig.capture import CycleSettings, run_capture_cycle

    class Ring:                        # the cycle needs only these of an LED ring here
        def __len__(self) -> int:
            return 2

        def all_off(self) -> None: ...

        def exposure(self, led: int) -> Any:
            return contextlib.nullcontext()

    camera, double = open_camera("nikon_d500.txt")
    camera.configure(CameraSettings(image_format="raw+jpeg"))
    session = run_capture_cycle(Ring(), camera, SessionStore(tmp_path).create(),  # type: ignore[arg-type]
                                CycleSettings(settle_s=0.0))
    images = read_manifest(session.path)["images"]
    assert [(r["file"], r["role"], r["led"]) for r in images] == [
        ("ambient.nef", "raw", None), ("ambient.jpg", "jpeg", None), ("0.nef", "raw", 0),
        ("0.jpg", "jpeg", 0), ("1.nef", "raw", 1), ("1.jpg", "jpeg", 1)]
    assert double.deleted == [f"capt{k:04d}.{e}" for k, e in enumerate(["nef", "jpg"] * 3)]
    assert (session.path / "1.jpg").read_bytes() == b"capt0005.jpg of shot 3"


def test_two_files_of_one_kind_for_one_exposure_are_refused_not_overwritten() -> None:
    from smartflash.rig.camera_api import CapturedFile
    from smartflash.rig.capture import _check_one_exposure

    _check_one_exposure((CapturedFile("/", "capt0000.cr2"), CapturedFile("/", "capt0001.jpg")))
    with pytest.raises(CameraError, match=r"two \.jpg files for one exposure \(capt0001.jpg, "
                                          r"capt0002.jpg\)"):
        _check_one_exposure((CapturedFile("/", "capt0001.jpg"),
                             CapturedFile("/", "capt0002.jpg")))


def test_an_unreadable_widget_is_one_line_not_a_bare_error() -> None:
    odd = Widget("aperture", "Aperture", GP_WIDGET_RADIO, "5.6", choices=["5.6"])
    odd.get_choices = lambda: (_ for _ in ()).throw(ValueError("bad choice list"))  # type: ignore
    gp, _ = _widget_camera(odd)
    camera = GPhotoCamera(gphoto=gp)
    camera.open()
    with pytest.raises(CameraSettingError, match=r"cannot read \(ValueError: bad choice list\)"):
        camera.configure(CameraSettings(aperture="8"))


def test_capture_target_by_meaning_and_no_burst_without_a_drive_mode() -> None:
    camera, double = open_camera("canon_powershot_sx60hs.txt")
    assert camera.configure(CameraSettings(capture_target="card")) == []
    assert double.sent == [("capturetarget", "Memory card")]
    (item,) = camera.capture()
    assert (item.folder, item.name) == ("/store_00020001/DCIM/100CANON", "IMG_0001.JPG")
    assert camera.supports_burst() is False        # a remote release, but no drive mode
    with pytest.raises(CameraError, match=r"drive mode is not reported over USB"):
        camera.start_burst()
    assert double.sent == [("capturetarget", "Memory card")]   # the release never pressed


def test_the_appliance_shows_the_camera_notices_on_the_oled(tmp_path, mock_factory) -> None:
    from test_appliance_helpers import make_rig

    world, appliance = make_rig(tmp_path, mock_factory)
    ctl = appliance.controller
    world.camera.notices = ["Single drive: set continuous drive on the camera for the fast "
                            "cycle", "Check the lens is on MF"]
    try:
        assert ctl._connect_camera() is None
        assert ctl._toast is not None and ctl._toast[0] == (
            "Single drive: set continuous drive on the camera for the fast cycle; Check the "
            "lens is on MF")
    finally:
        appliance.close()


def test_a_camera_in_af_stops_the_capture_with_the_fix_on_the_oled(tmp_path, mock_factory):
    from test_appliance_helpers import make_rig, pump

    world, appliance = make_rig(tmp_path, mock_factory)
    ctl = appliance.controller

    def refuse(settings: CameraSettings) -> list[str]:
        if settings.focus == "manual":
            raise CameraSettingError("camera's focus mode (focusmode) is 'AF-S': autofocus "
                                     f"refocuses between frames: {cw.MF_HOW}",
                                     oled="Camera in AF: switch lens to MF")
        return []

    world.camera.configure = refuse
    try:
        ctl.start()
        pump(ctl)
        assert ctl.state == "idle" and ctl.camera_status == "not connected"
        sessions = len(ctl.store.sessions())
        ctl.post("shutter")
        pump(ctl)
        assert ctl.state == "error" and ctl.error == ("Camera in AF: switch lens to MF",
                                                      "Fix camera; hold MODE")
        assert len(ctl.store.sessions()) == sessions          # nothing captured out of focus
    finally:
        ctl.shutdown()
        appliance.close()


@pytest.mark.parametrize(("value", "kind"), [("1", "manual"), ("2", "auto"), ("3", "auto"),
                                             ("32784", None)])
def test_ptp_focus_mode_numbers(value: str, kind: str | None) -> None:
    from smartflash.rig.camera_choices import ptp_focus_kind

    assert ptp_focus_kind(value) == kind


def test_ptp_white_balance_number_auto_becomes_daylight() -> None:
    """Where libgphoto2 lists PTP's WhiteBalance unnamed (/main/other/5005, the Sony #685
    dump): 2 (Automatic) is set to 4 (Daylight); the dump's own 32769 is a fixed preset."""
    camera, double = open_camera("sony_libgphoto2_685.txt")
    assert camera.configure(CameraSettings(white_balance="daylight")) == []
    assert double.sent == []                                   # 0x8001: fixed, kept
    double.dump.tree.get_child_by_name("5005").value = "2"
    assert camera.configure(CameraSettings(white_balance="daylight")) == []
    assert double.sent == [("5005", "4")]
