"""What a step read, by name, and the fingerprint of each such input.

A step's cache key is made of two parts:

* a **static** part known before the step runs: its name and version, the phenofuse version,
  its configuration section, the rig layout (which sensors exist, their kinds and bands, the
  master and the stereo pair), the sensors this capture has, the declared campaign context
  and the keys of the upstream steps it declared (``needs`` / ``uses``);
* the **inputs it actually read**, recorded while it ran by the
  :class:`~phenofuse.pipeline.framework.StepContext` under names such as ``image:ms550``,
  ``camera:ms550``, ``rig:ddtm``, ``file:/path/earnet.onnx``, ``time``, ``site``,
  ``exposure:ms550``, ``gain:ms550``.

A finished step's marker keeps both. A later run reuses it only when the static part is the
same *and* every recorded input still has the fingerprint it had (:func:`fingerprint`
recomputes one from its name without running the step).  The same function makes the
fingerprint while recording and while checking, so the two cannot drift apart.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from phenofuse.capture import Capture
from phenofuse.config import QcParams, RigConfig

_DIGESTS: dict[tuple[str, int, int, int, int], str] = {}


def file_digest(path: Path | None) -> str:
    """Content hash of a file (blake2b, 16 bytes), memoised on (path, size, mtime, ctime,
    inode).

    ``"missing"`` for a path that does not exist, ``"none"`` for no path. The change time and
    the inode make a rewrite that keeps the size and the modification time (``cp -p``,
    ``rsync -t``, a file renamed over it) hash again; only an in-place rewrite of the same
    size within the file system's timestamp resolution (a few ms) can go unseen.
    """
    if path is None:
        return "none"
    path = Path(path)
    try:
        st = path.stat()
    except OSError:
        return "missing"
    memo = (str(path), st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino)
    if memo not in _DIGESTS:
        h = hashlib.blake2b(digest_size=16)
        with path.open("rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
        _DIGESTS[memo] = h.hexdigest()
    return _DIGESTS[memo]


def jsonable(value: Any) -> Any:
    """A value made JSON-serialisable (pydantic models dumped, tuples as lists)."""
    if isinstance(value, BaseModel):
        return value.model_dump(mode="json")
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value


def digest(payload: Any) -> str:
    """Hash of a JSON-serialisable payload (blake2b, 16 bytes, keys sorted)."""
    blob = json.dumps(jsonable(payload), sort_keys=True, default=str).encode()
    return hashlib.blake2b(blob, digest_size=16).hexdigest()


def rig_relative(rig: RigConfig, value: str | None) -> Path | None:
    """A path given in rig.toml, resolved against the rig file's folder."""
    if not value:
        return None
    p = Path(value).expanduser()
    if p.is_absolute() or rig.source is None:
        return p
    return rig.source.parent / p


#: Field groups of a ``[cameras.NAME]`` table: a step that reads one field of a group depends
#: on the whole group (``camera:NAME:GROUP``); ``all`` is every field.
CAMERA_GROUPS: dict[str, tuple[str, ...]] = {
    "intrinsics": (
        "width",
        "height",
        "fx",
        "fy",
        "cx",
        "cy",
        "distortion",
        "hfov_deg",
        "vfov_deg",
    ),
    "pose": ("position_mm", "rotation_deg"),
    "band": ("band_nm", "bandwidth_nm", "filter_curve"),
    "bit_depth": ("bit_depth", "saturation_dn"),
    "response": ("response_model", "response_coefficients"),
    "dn_model": (
        "black_level",
        "dark_current_dn_s",
        "vignetting_polynomial",
        "vignetting_center_px",
        "flat_field",
        "row_gradient",
    ),
    "emissivity": ("emissivity",),
    "channel_gains": ("channel_gains",),
    "all": (),
}
#: Derived properties of a camera and the group they read.
CAMERA_PROPERTIES = {
    "focal_x": "intrinsics",
    "focal_y": "intrinsics",
    "principal_point": "intrinsics",
    "fov_deg": "intrinsics",
    "max_dn": "bit_depth",
    "has_dn_model": "dn_model",
}


def camera_group(attribute: str) -> str | None:
    """The field group a camera attribute belongs to (None: ``kind``, part of the layout)."""
    if attribute == "kind":
        return None
    if attribute in CAMERA_PROPERTIES:
        return CAMERA_PROPERTIES[attribute]
    for group, fields in CAMERA_GROUPS.items():
        if attribute in fields:
            return group
    return "all"


#: rig.toml fields that name a file: their fingerprint includes the file's content.
RIG_FILE_FIELDS = ("ddtm", "response")


@dataclass(frozen=True)
class Inputs:
    """Everything a step of one capture may read, and the fingerprint of each named input."""

    capture: Capture
    rig: RigConfig
    qc_params: QcParams
    timezone: str = "UTC"

    def fingerprint(self, name: str) -> Any:
        """The current fingerprint of the input called ``name`` (see the module docstring).

        Raises
        ------
        KeyError
            For a name no accessor records (a bug in a step).
        """
        kind, _, arg = name.partition(":")
        cap, rig = self.capture, self.rig
        if kind == "image":
            return file_digest(cap.images.get(arg))
        if kind == "camera":
            sensor, _, group = arg.partition(":")
            cam = rig.cameras.get(sensor)
            if cam is None:
                return None
            fields = CAMERA_GROUPS.get(group) or tuple(type(cam).model_fields)
            value = {f: jsonable(getattr(cam, f)) for f in fields}
            if "filter_curve" in fields and cam.filter_curve:
                value["filter_curve_file"] = file_digest(rig_relative(rig, cam.filter_curve))
            if "flat_field" in fields and cam.flat_field:
                value["flat_field_file"] = file_digest(rig_relative(rig, cam.flat_field))
            if group == "all":
                value["extra"] = jsonable(cam.model_extra)
            return value
        if kind == "exposure":
            return cap.exposures.get(arg)
        if kind == "gain":
            return cap.gain(arg)
        if kind == "rig":
            value = jsonable(getattr(rig, arg))
            if arg in RIG_FILE_FIELDS:
                return [value, file_digest(rig_relative(rig, value))]
            return value
        if kind == "file":
            return file_digest(Path(arg))
        if name == "time":
            return cap.time.isoformat()
        if name == "site":
            return jsonable(cap.site)
        if name == "timezone":
            return self.timezone
        if name == "ils":
            return file_digest(cap.ils_path)
        if name == "qc":
            return self.qc_params.model_dump(mode="json")
        raise KeyError(f"no input called {name!r}")

    def unchanged(self, recorded: dict[str, Any]) -> bool:
        """True when every recorded input still has its recorded fingerprint."""
        try:
            return all(jsonable(self.fingerprint(n)) == v for n, v in recorded.items())
        except KeyError:
            return False


def rig_layout(rig: RigConfig) -> dict[str, Any]:
    """What every step depends on: the sensors, their kinds, image sizes and bands (the
    order of the bands), the master, the stereo pair and the RGB camera of the colour tests."""
    return {
        "master": rig.master,
        "stereo": None if rig.stereo is None else [rig.stereo.left, rig.stereo.right],
        "rgb": rig.rgb_camera(),
        "cameras": {
            n: [c.kind, c.width, c.height, c.band_nm] for n, c in sorted(rig.cameras.items())
        },
    }
