"""Reading and writing ``rig.toml`` for the calibration commands, and reading their images.

Every calibration command (intrinsics, stereo, poses, DDTM, response, white balance, all)
writes its result into the rig file the same way: validated as a
:class:`~phenofuse.config.RigConfig`, the old file copied to a dated backup
``rig.toml.<YYYY-MM-DDTHHMMSS>.bak`` (the time it was replaced; an older backup is never
overwritten, so every previous version is kept) and to ``rig.toml.bak`` (the latest previous
version, as before), the new one written atomically with ``tomli_w`` (comments are not
kept: the file is re-serialised).
"""

from __future__ import annotations

import os
import shutil
import tempfile
import tomllib
from datetime import datetime
from pathlib import Path

import numpy as np

from phenofuse.calibrate.intrinsics import CalibrationError

__all__ = [
    "camera_table",
    "dated_backup_path",
    "load_rig_toml",
    "read_target_image",
    "write_rig_toml",
]

#: Time stamp of a dated backup (local time, no colons: valid on every file system).
BACKUP_STAMP = "%Y-%m-%dT%H%M%S"


def read_target_image(path: Path) -> np.ndarray:
    """A calibration image as an array (TIFF through phenofuse.io, other formats through
    OpenCV, colour as RGB); refuses unreadable and single-valued (blank) images with a
    :class:`CalibrationError` naming the file."""
    from phenofuse.io.images import InputError, read_image

    try:
        if path.suffix.lower() in (".tif", ".tiff"):
            img = read_image(path, path.stem)
        else:
            import cv2

            img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise CalibrationError("unreadable", f"{path}: not a readable image")
            if img.ndim == 3:
                img = cv2.cvtColor(img[..., :3], cv2.COLOR_BGR2RGB)
    except InputError as exc:
        raise CalibrationError("unreadable", exc.message) from exc
    a = np.asarray(img)
    if a.size == 0 or float(np.nanmax(a)) <= float(np.nanmin(a)):
        raise CalibrationError(
            "blank_image", f"{path.name} holds a single value (lens cap? all-black frame)"
        )
    return a


def load_rig_toml(path: Path) -> dict:
    """The rig file as a dict; a missing file is a :class:`CalibrationError`."""
    if not path.is_file():
        raise CalibrationError("missing_rig", f"{path}: rig.toml not found")
    with path.open("rb") as f:
        return tomllib.load(f)


def camera_table(rig: dict, name: str, path: Path) -> dict:
    """``[cameras.NAME]`` of a loaded rig file; an unknown camera is a
    :class:`CalibrationError` listing the known ones."""
    cams = rig.get("cameras", {})
    if name not in cams:
        raise CalibrationError(
            "unknown_camera",
            f"camera {name!r} is not in {path} (cameras: {', '.join(cams) or 'none'})",
        )
    return cams[name]


def dated_backup_path(path: Path, when: datetime | None = None) -> Path:
    """A backup name for ``path`` that no file has yet: ``<name>.<YYYY-MM-DDTHHMMSS>.bak``
    (local time ``when``, default now), ``<name>.<stamp>-2.bak``, ``-3`` ... when a backup
    of the same second exists."""
    path = Path(path)
    stamp = (when or datetime.now()).strftime(BACKUP_STAMP)
    candidate = path.with_name(f"{path.name}.{stamp}.bak")
    k = 2
    while candidate.exists():
        candidate = path.with_name(f"{path.name}.{stamp}-{k}.bak")
        k += 1
    return candidate


def write_rig_toml(path: Path, rig: dict) -> Path | None:
    """Write ``rig`` to ``path`` atomically with ``tomli_w``, keeping the old file.

    The old file is copied to a new dated backup (:func:`dated_backup_path`:
    ``rig.toml.2026-12-17T221530.bak``; earlier backups are never overwritten) and to
    ``<path>.bak`` (the latest previous version). The result is validated as a
    :class:`~phenofuse.config.RigConfig` before anything is written.

    Returns
    -------
    pathlib.Path or None
        The dated backup (None when there was no old file).
    """
    import tomli_w

    from phenofuse.config import RigConfig

    RigConfig.model_validate(rig)
    path = Path(path)
    backup = None
    if path.exists():
        backup = dated_backup_path(path)
        shutil.copy2(path, backup)
        shutil.copy2(path, path.with_name(path.name + ".bak"))
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            tomli_w.dump(rig, f)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return backup
