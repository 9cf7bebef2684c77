"""Small simulated session trees for the batch tests: appliance session folders written by
the session store (core/session.py: manifest with each image's sha256), prototype-layout
folders, calibration captures that must be skipped, and one corrupted session."""

from __future__ import annotations

import shutil
from pathlib import Path

from smartflash.appliance.locate import new_pose_session
from smartflash.core.atomic import atomic_write_bytes
from smartflash.core.session import Session, SessionStore
from smartflash.sim.session import render_session

SIZE = (324, 216)


def fill(session: Session, rendered: Path) -> Path:
    """`rendered`'s frames stored into `session` as the capture cycle stores them, and the
    lights.txt the appliance writes before solving."""
    for name in ["ambient.jpg", *(f"{k}.jpg" for k in range(8))]:
        led = None if name == "ambient.jpg" else int(name.split(".")[0])
        session.add_image(name, (rendered / name).read_bytes(), led)
    atomic_write_bytes(session.path / "lights.txt", (rendered / "lights.txt").read_bytes())
    session.mark_complete()
    return session.path


def corrupt(path: Path) -> None:
    """Flip bytes in the middle of a file (a bad card, a bad copy)."""
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle:middle + 64] = bytes(b ^ 0xFF for b in data[middle:middle + 64])
    path.write_bytes(bytes(data))


def session_tree(root: Path, size: tuple[int, int] = SIZE) -> dict[str, list[Path]]:
    """ROOT/data/sessions/<4 appliance sessions, the last corrupted>,
    ROOT/data/calibration-sessions/calib-1/pose-0 (an appliance pose capture),
    ROOT/prototype/{a,b} (plain layout) and ROOT/prototype/calib/pose-0 (a plain pose folder):
    6 sessions, 5 sound, 1 corrupt, and 2 calibration folders."""
    renders = root.parent / f"{root.name}-renders"
    scenes = ["sphere", "relief", "can", "blocks", "paper-ridge", "sphere"]
    rendered = [render_session(renders / f"r{k}", scene, size=size, seed=k)
                for k, scene in enumerate(scenes)]
    store = SessionStore(root / "data")
    sessions = [fill(store.create(), r) for r in rendered[:4]]
    corrupt(sessions[-1] / "3.jpg")
    plain = []
    for name, source in (("a", rendered[4]), ("b", rendered[5])):
        target = root / "prototype" / name
        shutil.copytree(source, target)
        plain.append(target)
    pose = fill(new_pose_session(store.root, "calib-1", 0), rendered[0])
    plain_pose = root / "prototype" / "calib" / "pose-0"
    shutil.copytree(rendered[0], plain_pose)
    (plain_pose / "lights.txt").unlink()
    return {"sound": [*sessions[:3], *plain], "corrupt": [sessions[-1]],
            "calibration": [pose, plain_pose]}
