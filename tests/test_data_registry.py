"""The shared test data against tests/data/registry.toml, and the resolver that finds them.

``test_registered_file_is_intact`` catches a corrupted or partial copy of the data: every
registered file has its size, and its SHA-256 when it is at most :data:`HASH_LIMIT` bytes.
"""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

#: Files above this size are checked by size only (hashing them would slow the suite).
HASH_LIMIT = 20 * 2**20
REPO = Path(__file__).resolve().parents[1]


def test_registered_file_is_intact(shared_data, registered_file):
    path = shared_data / registered_file["path"]
    assert path.is_file(), f"{path} is missing"
    size = path.stat().st_size
    assert size == registered_file["size"], (
        f"{path}: {size} bytes, registered {registered_file['size']}"
    )
    if size <= HASH_LIMIT:
        with path.open("rb") as f:
            digest = hashlib.file_digest(f, "sha256").hexdigest()
        assert digest == registered_file["sha256"], f"{path}: SHA-256 {digest} differs"


def test_registry_is_well_formed(data_registry):
    paths = []
    for name, ds in data_registry.items():
        assert ds["source"] and ds["licence"], name
        for user in ds["used_by"]:  # the test modules that read the set name its folder
            assert name in (REPO / user).read_text(encoding="utf-8"), (name, user)
        for f in ds["files"]:
            assert f["path"].startswith(f"{name}/") and ".." not in f["path"].split("/"), f
            assert isinstance(f["size"], int) and f["size"] > 0, f
            assert re.fullmatch(r"[0-9a-f]{64}", f["sha256"]), f
            paths.append(f["path"])
    assert len(paths) == len(set(paths))


def test_resolver(data_resolver, monkeypatch, tmp_path, data_registry):
    """$PHENOFUSE_TEST_DATA wins when set; a missing or empty folder is "not found"."""
    monkeypatch.setenv("PHENOFUSE_TEST_DATA", str(tmp_path / "nonexistent"))
    root, where = data_resolver()
    assert root is None and "no such folder" in where
    monkeypatch.setenv("PHENOFUSE_TEST_DATA", str(tmp_path))
    root, where = data_resolver()
    assert root is None and "none of the data sets" in where
    first, *others = sorted(data_registry)
    for name in others:
        (tmp_path / name).mkdir()
    root, where = data_resolver()
    assert root is None and where.endswith(f"lacks {first}/")
    (tmp_path / first).mkdir()
    assert data_resolver() == (tmp_path, f"PHENOFUSE_TEST_DATA={tmp_path}")
    monkeypatch.delenv("PHENOFUSE_TEST_DATA")
    assert "(PHENOFUSE_TEST_DATA unset)" in data_resolver()[1]  # the default, found or not
