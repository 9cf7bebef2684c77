"""Session store: never reuse a folder, never overwrite an image, manifests that verify."""

from __future__ import annotations

import hashlib
import json

import pytest

from smartflash.core.session import (
    SessionError,
    SessionStore,
    is_fat_safe,
    open_session,
    read_manifest,
    verify_session,
)


def test_folders_are_fat_safe_and_unique(tmp_path):
    store = SessionStore(tmp_path)
    names = {store.create().name for _ in range(5)}
    assert len(names) == 5
    assert all(is_fat_safe(name) and ":" not in name for name in names)
    assert len(store.sessions()) == 5


def test_image_is_never_overwritten(tmp_path):
    session = SessionStore(tmp_path).create()
    session.add_image("0.jpg", b"first", 0)
    with pytest.raises(FileExistsError):
        session.add_image("0.jpg", b"second", 0)
    assert (session.path / "0.jpg").read_bytes() == b"first"
    assert len(read_manifest(session.path)["images"]) == 1


@pytest.mark.parametrize("name", ["a:b.jpg", "../x.jpg", "session.json", "é.jpg", ".hidden"])
def test_unsafe_image_names_are_refused(tmp_path, name):
    session = SessionStore(tmp_path).create()
    with pytest.raises(SessionError, match="unsafe image name"):
        session.add_image(name, b"x", 0)


def test_manifest_records_checksums_and_status(tmp_path):
    session = SessionStore(tmp_path).create(info={"camera": {"model": "test"}})
    record = session.add_image("ambient.jpg", b"dark", None, {"capture_s": 0.5})
    assert record["sha256"] == hashlib.sha256(b"dark").hexdigest()
    manifest = read_manifest(session.path)
    assert manifest["status"] == "incomplete"
    assert manifest["camera"] == {"model": "test"}
    assert manifest["images"][0]["bytes"] == 4
    session.mark_complete()
    assert read_manifest(session.path)["status"] == "complete"
    assert verify_session(session.path) == []
    (session.path / "ambient.jpg").unlink()
    assert verify_session(session.path) == [f"{session.path / 'ambient.jpg'}: missing"]


def test_no_temp_files_left_behind(tmp_path):
    session = SessionStore(tmp_path).create()
    for i in range(3):
        session.add_image(f"{i}.jpg", bytes([i]) * 10, i)
    assert sorted(p.name for p in session.path.iterdir()) == ["0.jpg", "1.jpg", "2.jpg",
                                                             "session.json"]


def test_reopen_keeps_the_manifest(tmp_path):
    session = SessionStore(tmp_path).create()
    session.add_image("0.jpg", b"x", 0)
    again = open_session(session.path)
    again.manifest["exports"].append({"stick": "TEST"})
    again.save()
    assert json.loads((session.path / "session.json").read_text())["exports"] == [
        {"stick": "TEST"}]
    assert len(read_manifest(session.path)["images"]) == 1


@pytest.mark.parametrize("content, message", [
    (None, "no session manifest"),
    ("{not json", "unreadable manifest"),
    ('{"images": 3}', "lacks an 'images' list"),
])
def test_bad_manifests_name_the_file(tmp_path, content, message):
    if content is not None:
        (tmp_path / "session.json").write_text(content)
    with pytest.raises(SessionError, match=message) as info:
        read_manifest(tmp_path)
    assert str(tmp_path / "session.json") in str(info.value)
