"""ISA-Tab checks with ``isatools``, run in an isolated virtual environment.

isatools (the ISA-Tab reference library) pins numpy and pandas versions that clash with the
project's, so it lives in its own virtual environment, ``.venv-isatab/`` at the repository
root (git-ignored), and runs ``isatab_check.py`` there in a subprocess. The environment is
built on first use, and rebuilt when its stamp file does not record :data:`ISATOOLS_VERSION`
and this Python's version; a file lock keeps parallel sessions from building it at once.

The session fixture :func:`isatab_tools` gives ``validate(folder)`` (the isatools validation
report) and ``load(folder)`` (a JSON summary of what ``isatools.isatab.load`` parsed); see
``isatab_check.py`` for both. One worker process answers all calls of a session (importing
isatools takes about 15 s).
"""

from __future__ import annotations

import fcntl
import json
import os
import select
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest

#: The isatools release the checks run with (the isolated venv is rebuilt when it changes).
ISATOOLS_VERSION = "0.14.3"
REPO = Path(__file__).resolve().parents[3]
VENV = REPO / ".venv-isatab"
VENV_PYTHON = VENV / "bin" / "python"
STAMP = VENV / ".isatab-stamp"
LOCK = VENV / ".build.lock"
SCRIPT = Path(__file__).with_name("isatab_check.py")
#: Seconds allowed for building the venv (pip install measured at ~45 s), and waiting for it.
BUILD_TIMEOUT = 900
#: Seconds allowed for one validate/load call (the first one includes importing isatools).
CALL_TIMEOUT = 300
PIP_INSTALL = ("-m", "pip", "install", "-q", "--no-compile", "--disable-pip-version-check")


def stamp_text() -> str:
    return f"isatools=={ISATOOLS_VERSION} python=={sys.version_info[0]}.{sys.version_info[1]}\n"


def venv_ready() -> bool:
    try:
        return VENV_PYTHON.exists() and STAMP.read_text(encoding="utf-8") == stamp_text()
    except OSError:
        return False


def manual_build_instructions() -> str:
    return (
        f"build it by hand (needs the Python package registry), from {REPO}:\n"
        f"  rm -rf {VENV.name} && {sys.executable} -m venv {VENV.name} && "
        f"{VENV.name}/bin/python {' '.join(PIP_INSTALL[:3])} isatools=={ISATOOLS_VERSION} && "
        f"printf '{stamp_text().strip()}\\n' > {VENV.name}/{STAMP.name}"
    )


def _run(cmd: list[str], timeout: float) -> None:
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)
    if proc.returncode != 0:
        tail = (proc.stdout + proc.stderr).strip()[-3000:]
        raise RuntimeError(f"{' '.join(cmd)} exited with {proc.returncode}:\n{tail}")


def build_venv() -> None:
    """(Re)build ``.venv-isatab`` with isatools ``ISATOOLS_VERSION``; keeps only the lock."""
    for child in VENV.iterdir():
        if child == LOCK:
            continue
        if child.is_dir() and not child.is_symlink():
            shutil.rmtree(child)
        else:
            child.unlink()
    _run([sys.executable, "-m", "venv", str(VENV)], timeout=300)
    _run([str(VENV_PYTHON), *PIP_INSTALL, f"isatools=={ISATOOLS_VERSION}"], timeout=BUILD_TIMEOUT)
    _run([str(VENV_PYTHON), "-W", "ignore", "-c", "import isatools.isatab"], timeout=300)
    STAMP.write_text(stamp_text(), encoding="utf-8")


def ensure_venv() -> Path:
    """The isolated venv's Python, built first under a file lock when missing or stale."""
    if venv_ready():
        return VENV_PYTHON
    VENV.mkdir(exist_ok=True)
    with open(LOCK, "a+") as lock:
        deadline = time.monotonic() + BUILD_TIMEOUT
        while True:
            try:
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > deadline:
                    pytest.fail(
                        f"waited {BUILD_TIMEOUT} s for another build of {VENV} ({LOCK} is "
                        f"locked); {manual_build_instructions()}",
                        pytrace=False,
                    )
                time.sleep(0.5)
        failure = None
        try:
            if not venv_ready():  # another session may have built it meanwhile
                build_venv()
        except (OSError, RuntimeError, subprocess.SubprocessError) as exc:
            failure = f"could not build the isatools environment {VENV}: {exc}"
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
    if failure:
        pytest.fail(f"{failure}\n{manual_build_instructions()}", pytrace=False)
    return VENV_PYTHON


def _build_in_background() -> None:
    try:
        ensure_venv()
    except BaseException:  # noqa: BLE001 - pytest.fail's outcome too: the fixture retries and reports
        pass


def pytest_collection_modifyitems(session, config, items) -> None:
    """When the session will need the venv and it is not ready, start building it now, in a
    background thread: the ~45-s install then overlaps the tests collected before these (the
    fixture waits on the same file lock)."""
    here = Path(__file__).parent
    if venv_ready() or not any(Path(str(item.path)).is_relative_to(here) for item in items):
        return
    threading.Thread(target=_build_in_background, name="isatab-venv", daemon=True).start()


class IsaTabCheckError(RuntimeError):
    """isatab_check.py could not carry out a request (not a validation finding)."""


class IsaTabTools:
    """``validate`` / ``load`` ISA-Tab folders with isatools in the isolated venv."""

    Error = IsaTabCheckError

    def __init__(self, python: Path, workdir: Path):
        self.python = python
        self.script = SCRIPT
        self._workdir = workdir
        self._proc: subprocess.Popen | None = None
        self._stderr = None
        self._next_id = 0

    # -- public API ---------------------------------------------------------------------------

    def validate(self, folder: Path, config: str = "miappe") -> dict:
        """Validate the investigation ``i_*.txt`` in ``folder`` (exactly one) with
        ``isatools.isatab.validate``.

        Returns the report: ``errors``, ``warnings``, ``info`` (lists of ``{"message",
        "supplemental", "code"}`` as isatools gives them), ``validation_finished``, plus
        ``investigation`` (file name), ``config``, ``log`` (validator log lines) and ``stdout``
        (what isatools printed). ``config``: ``"miappe"`` (isatools' configurations plus
        MIAPPE study and phenotyping assay ones), ``"isatools"`` (bundled only) or a directory.
        """
        return self._call("validate", folder, config=config)

    def load(self, folder: Path) -> dict:
        """Parse the investigation in ``folder`` with ``isatools.isatab.load`` and return a
        summary: identifier, title, comments, contacts, and per study its identifier, title,
        filename, counts and names of sources / samples, process sequence length, assays
        (filename, measurement / technology type, data files), design descriptors (with their
        comments), factors, protocols with parameters, contacts and comments."""
        return self._call("load", folder)

    def close(self) -> None:
        if self._proc is not None:
            if self._proc.stdin:
                self._proc.stdin.close()
            try:
                self._proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
            self._proc = None
        if self._stderr is not None:
            self._stderr.close()
            self._stderr = None

    # -- worker -------------------------------------------------------------------------------

    def _start(self) -> subprocess.Popen:
        if self._proc is None or self._proc.poll() is not None:
            self.close()
            self._stderr = open(self._workdir / "isatab_check.stderr", "w+", encoding="utf-8")
            self._proc = subprocess.Popen(
                [str(self.python), "-I", str(self.script), "serve"],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=self._stderr,
                text=True,
                cwd=self._workdir,
                env={**os.environ, "PYTHONUNBUFFERED": "1"},
            )
        return self._proc

    def _stderr_tail(self) -> str:
        if self._stderr is None:
            return ""
        self._stderr.flush()
        self._stderr.seek(0)
        return self._stderr.read()[-3000:]

    def _call(self, command: str, folder: Path, **extra) -> dict:
        proc = self._start()
        self._next_id += 1
        request = {"id": self._next_id, "command": command, "folder": str(Path(folder).resolve())}
        request.update(extra)
        try:
            proc.stdin.write(json.dumps(request) + "\n")
            proc.stdin.flush()
            ready, _, _ = select.select([proc.stdout], [], [], CALL_TIMEOUT)
            line = proc.stdout.readline() if ready else None
        except (BrokenPipeError, OSError):
            line = ""
        if not line:
            why = f"no answer in {CALL_TIMEOUT} s" if line is None else "the worker exited"
            proc.kill()
            proc.wait()
            raise IsaTabCheckError(
                f"isatab_check.py {command} {folder}: {why}\n{self._stderr_tail()}"
            )
        answer = json.loads(line)
        if answer.get("id") != request["id"]:
            raise IsaTabCheckError(
                f"isatab_check.py answered {answer.get('id')} to {request['id']}"
            )
        if not answer["ok"]:
            raise IsaTabCheckError(f"isatab_check.py {command} {folder}: {answer['error']}")
        return answer["result"]


@pytest.fixture(scope="session")
def isatab_tools():
    """An :class:`IsaTabTools` (``validate(folder)``, ``load(folder)``) backed by isatools
    ``ISATOOLS_VERSION`` in ``.venv-isatab/``, built on first use."""
    python = ensure_venv()
    workdir = Path(tempfile.mkdtemp(prefix="isatab-check-"))
    tools = IsaTabTools(python, workdir)
    try:
        yield tools
    finally:
        tools.close()
        shutil.rmtree(workdir, ignore_errors=True)
