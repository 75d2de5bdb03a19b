"""Reading and writing ``rig.toml`` for the calibration commands, and reading their images.

Every calibration command (intrinsics, stereo, response, white balance) writes its result
into the rig file the same way: validated as a :class:`~phenofuse.config.RigConfig`, the
old file copied to ``rig.toml.bak``, the new one written atomically with ``tomli_w``
(comments are not kept: the file is re-serialised).
"""

from __future__ import annotations

import os
import shutil
import tempfile
import tomllib
from pathlib import Path

import numpy as np

from phenofuse.calibrate.intrinsics import CalibrationError

__all__ = ["camera_table", "load_rig_toml", "read_target_image", "write_rig_toml"]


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


def write_rig_toml(path: Path, rig: dict) -> Path | None:
    """Write ``rig`` to ``path`` atomically with ``tomli_w``; the old file is copied to
    ``<path>.bak`` first. Returns the backup path (None when there was no old file).

    The result is validated as a :class:`~phenofuse.config.RigConfig` before writing.
    """
    import tomli_w

    from phenofuse.config import RigConfig

    RigConfig.model_validate(rig)
    path = Path(path)
    backup = None
    if path.exists():
        backup = path.with_name(path.name + ".bak")
        shutil.copy2(path, backup)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            tomli_w.dump(rig, f)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return backup
