"""One command at a time writes a campaign's results: the run lock of its output folder.

``phenofuse run`` and ``phenofuse analyse`` hold :func:`campaign_lock` on the campaign's
output folder (``results/``, the folder of ``results.duckdb``) from before they write
anything until they end; a second command on the same campaign is refused at once with
:class:`CampaignLocked`, which names the holder (pid, host, command, since when).

The lock is an advisory OS lock (``flock`` on POSIX, ``msvcrt.locking`` on Windows) on
``<output>/.phenofuse.lock``: the OS releases it when its process ends, however it ends
(``kill -9`` included), so a crash never leaves a stale lock. The file holds the holder's
description (JSON) for the message and is removed on release; a file left by a killed
process means nothing, the next command takes it over. The lock is re-entrant within one
process (``run`` ends with the analysis, which takes it again): it excludes other processes,
not other threads of the holder (nor a child it forks, which shares it). On a network file
system it is as reliable as that system's locks (NFS: ``flock`` is emulated by ``fcntl``
locks, which lockd serves across hosts).
"""

from __future__ import annotations

import json
import os
import socket
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import AbstractContextManager, contextmanager, nullcontext
from dataclasses import asdict, dataclass
from datetime import datetime
from pathlib import Path

#: The lock file, in the campaign's output folder.
LOCK_NAME = ".phenofuse.lock"


#: How long a refused command waits for the holder's description to appear (s): the holder
#: writes it right after it took the lock.
_DESCRIPTION_WAIT_S = 0.5

#: Byte locked on Windows (``msvcrt.locking`` locks a range: one past the description).
_WINDOWS_BYTE = 1 << 20


@dataclass(frozen=True)
class LockHolder:
    """Who holds a campaign's lock.

    Attributes
    ----------
    pid
        Process id of the holder (0 when its description could not be read).
    host
        Host name the holder runs on.
    what
        The command that took the lock (``run``, ``analyse``, ...).
    since
        When it took the lock (ISO 8601, local time with its UTC offset).
    """

    pid: int = 0
    host: str = ""
    what: str = ""
    since: str = ""

    @classmethod
    def me(cls, what: str) -> LockHolder:
        """This process, taking the lock now for ``what``."""
        now = datetime.now().astimezone().isoformat(timespec="seconds")
        return cls(os.getpid(), socket.gethostname(), what, now)

    @classmethod
    def parse(cls, text: str) -> LockHolder | None:
        """The holder described by a lock file's text; None when it is not one (yet)."""
        try:
            data = json.loads(text)
            return cls(int(data["pid"]), str(data["host"]), str(data["what"]), str(data["since"]))
        except (ValueError, KeyError, TypeError):
            return None


class CampaignLocked(RuntimeError):
    """Another process holds the campaign's lock: this command must not write its results.

    Attributes
    ----------
    folder
        The campaign's output folder.
    holder
        Who holds it (``pid`` 0 when its description could not be read).
    """

    def __init__(self, folder: Path, holder: LockHolder):
        self.folder, self.holder = folder, holder
        h = holder
        if h.pid:
            where = "" if h.host == socket.gethostname() else f" on {h.host}"
            message = (
                f"{folder}: the campaign is in use by another 'phenofuse {h.what}' (pid {h.pid}"
                f" on {h.host}, since {h.since}); wait for it to finish, or stop process "
                f"{h.pid}{where} and run again"
            )
        else:
            message = (
                f"{folder}: the campaign is in use by another phenofuse command (it holds "
                f"{folder / LOCK_NAME}); wait for it to finish and run again"
            )
        super().__init__(message)


@dataclass
class _Held:
    fd: int
    count: int
    created: bool


_held: dict[Path, _Held] = {}
_guard = threading.Lock()


@contextmanager
def campaign_lock(output_dir: str | Path, what: str = "run") -> Iterator[LockHolder]:
    """Hold the run lock of a campaign's output folder (created if missing).

    Parameters
    ----------
    output_dir
        The campaign's output folder (``cfg.output_dir``).
    what
        The command taking it, for the message another command prints (``run``, ...).

    Yields
    ------
    LockHolder
        This process' description (the first holder's, when the process already held it).

    Raises
    ------
    CampaignLocked
        At once (no waiting) when another process holds it.
    """
    folder = Path(output_dir).resolve()
    with _guard:
        held = _held.get(folder)
        if held is None:
            created = not folder.is_dir()
            held = _held[folder] = _Held(_acquire(folder, what), 0, created)
        held.count += 1
    try:
        yield _read_holder(held.fd) or LockHolder.me(what)
    finally:
        with _guard:
            held.count -= 1
            if held.count == 0:
                del _held[folder]
                _release(folder, held)


def lock_if_present(output_dir: str | Path, what: str) -> AbstractContextManager:
    """:func:`campaign_lock` of an output folder that exists; nothing to hold otherwise.

    For the commands that read or add to what a run wrote (``analyse``, ``export``,
    ``report``): with no results folder there is no run to exclude, and taking the lock would
    create the folder.

    Raises
    ------
    CampaignLocked
        On entering, when another process holds the lock.
    """
    folder = Path(output_dir)
    return campaign_lock(folder, what) if folder.is_dir() else nullcontext()


def _acquire(folder: Path, what: str) -> int:
    """Lock ``folder/LOCK_NAME``, write this process' description; the open descriptor."""
    path = folder / LOCK_NAME
    for _ in range(20):
        folder.mkdir(parents=True, exist_ok=True)
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except FileNotFoundError:  # the folder was just removed by a finishing holder
            continue
        try:
            if not _try_lock(fd):
                holder = _wait_description(fd)
                raise CampaignLocked(folder, holder or LockHolder())
            if _same_file(fd, path):
                os.ftruncate(fd, 0)
                os.lseek(fd, 0, os.SEEK_SET)
                os.write(fd, json.dumps(asdict(LockHolder.me(what))).encode())
                return fd
        except BaseException:
            os.close(fd)
            raise
        os.close(fd)  # we locked a file its holder had just removed: take the new one
    raise CampaignLocked(folder, LockHolder())


def _release(folder: Path, held: _Held) -> None:
    """Remove the lock file (and the folder when this lock created it and it stayed empty),
    then unlock. Removing it before unlocking keeps a process that opened the old file from
    holding a lock nobody else sees (it checks the path still names the file it locked)."""
    path = folder / LOCK_NAME
    if sys.platform == "win32":  # an open file cannot be removed there
        os.close(held.fd)
    try:
        path.unlink(missing_ok=True)
        if held.created:
            folder.rmdir()
    except OSError:
        pass  # not empty (the command wrote results), or in use
    finally:
        if sys.platform != "win32":
            os.close(held.fd)


def _same_file(fd: int, path: Path) -> bool:
    try:
        st = path.stat()
    except FileNotFoundError:
        return False
    own = os.fstat(fd)
    return (st.st_dev, st.st_ino) == (own.st_dev, own.st_ino)


def _read_holder(fd: int) -> LockHolder | None:
    text = os.pread(fd, 4096, 0) if hasattr(os, "pread") else _read_from_start(fd)
    return LockHolder.parse(text.decode("utf-8", "replace"))


def _read_from_start(fd: int) -> bytes:
    os.lseek(fd, 0, os.SEEK_SET)
    return os.read(fd, 4096)


def _wait_description(fd: int) -> LockHolder | None:
    """The holder's description; it may not be written yet when it has just taken the lock."""
    deadline = time.monotonic() + _DESCRIPTION_WAIT_S
    while (holder := _read_holder(fd)) is None and time.monotonic() < deadline:
        time.sleep(0.02)
    return holder


if sys.platform == "win32":
    import msvcrt

    def _try_lock(fd: int) -> bool:
        os.lseek(fd, _WINDOWS_BYTE, os.SEEK_SET)
        try:
            msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)
        except OSError:
            return False
        return True

else:
    import fcntl

    def _try_lock(fd: int) -> bool:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return False
        return True
