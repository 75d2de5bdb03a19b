"""What the worker does about faults: a full disk, inputs that change during the run, what a
killed process left (docs/architecture.md#faults).

A failure met here is *transient*: the worker writes no cache marker for it, so the next run
computes the step again (a failure of the step itself is cached as usual).
"""

from __future__ import annotations

import contextlib
import errno
import os
from pathlib import Path
from typing import Any

from phenofuse.io.images import TMP_SUFFIX, write_json, write_tiff
from phenofuse.pipeline.inputs import Inputs
from phenofuse.qc import Qc

#: ``errno`` values of a full output disk (or of a full quota).
DISK_FULL_ERRNOS = frozenset({errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC)})

#: Reason of the steps of a capture not run after its disk was found full.
NOT_RUN_DISK_FULL = "not_run:disk_full"


class WriteFailed(Exception):
    """A file of a capture folder could not be written (the file system's ``OSError``).

    Attributes
    ----------
    path : Path
        The file (its final name, not the temporary one).
    error : OSError
        The file system's error.
    """

    def __init__(self, path: Path, error: OSError):
        super().__init__(f"{path}: {error}")
        self.path = path
        self.error = error


def write_failure(path: Path | str, error: OSError) -> Qc:
    """The qc record of a file that could not be written.

    Parameters
    ----------
    path
        The file (its final name, not the temporary one).
    error
        The file system's error.

    Returns
    -------
    Qc
        ``disk_full`` for a full disk or quota (ENOSPC, EDQUOT): "disk full (No space left on
        device) while writing <file>: free space and rerun"; ``write_failed`` otherwise.
    """
    why = error.strerror or (os.strerror(error.errno) if error.errno else str(error))
    if error.errno in DISK_FULL_ERRNOS:
        return Qc(
            "disk_full",
            f"disk full ({why}) while writing {path}: free space and rerun",
            "error",
            "free space on the output disk (or raise the quota) and run again: finished "
            "steps are kept, this capture's others are computed",
        )
    return Qc(
        "write_failed",
        f"cannot write {path} ({why}): check the output folder and rerun",
        "error",
        "make the output folder writable and run again",
    )


def input_changed(name: str, inputs: Inputs, capture_id: str, step: str) -> Qc:
    """The qc record of an input that changed while its capture was processed.

    Parameters
    ----------
    name
        The input as recorded (``image:ms800``, ``file:/path``, ``ils``...).
    inputs
        The capture's inputs (the file of the name).
    capture_id, step
        Where it was read.

    Returns
    -------
    Qc
        ``input_changed:<sensor>`` for an image (``:<file name>`` for a file, ``:ils``...),
        naming the file.
    """
    kind, _, arg = name.partition(":")
    cap = inputs.capture
    if kind == "image":
        short, what = arg, str(cap.images.get(arg, arg))
    elif kind == "file":
        short, what = Path(arg).name, arg
    elif kind == "camera":
        short = arg.partition(":")[0]
        what = f"a file of camera {short}"
    elif kind == "rig":
        short, what = arg, f"the {arg} file of rig.toml"
    elif name == "ils":
        short, what = "ils", str(cap.ils_path)
    else:
        short, what = name, name
    return Qc(
        f"input_changed:{short}",
        f"{what} changed while capture {capture_id} was processed (the {step} step read it): "
        "its results were not kept; rerun to compute them from the new content",
        "error",
        "rerun once nothing writes the campaign's inputs (e.g. when the copy from the rig "
        "has finished)",
    )


def changed_inputs(reads: dict[str, Any], seen: dict[str, Any], inputs: Inputs) -> list[str]:
    """The inputs a step read that changed while its capture was processed.

    Changed: recorded by an earlier step of the capture with another fingerprint (a
    capture's images are read once: the step got the pixels of the first read), or no longer
    with the fingerprint the step recorded (the file changed during the step, or between its
    fingerprint and its read).

    Parameters
    ----------
    reads
        Input name -> fingerprint recorded by the step.
    seen
        Input name -> fingerprint first recorded for the capture; the new names are added.
    inputs
        The capture's inputs (the current fingerprints).

    Returns
    -------
    list of str
        The names that changed, in the order read.
    """
    changed = []
    for name, value in reads.items():
        first = seen.setdefault(name, value)
        if first != value or not inputs.unchanged({name: value}):
            changed.append(name)
    return changed


def remove_outputs(folder: Path, rasters: list[str], files: list[str]) -> None:
    """Delete rasters (``<name>.tif``) and files (``<name>.json``) of a capture folder."""
    for path in [folder / f"{r}.tif" for r in rasters] + [folder / f"{f}.json" for f in files]:
        with contextlib.suppress(OSError):
            path.unlink(missing_ok=True)


def remove_leftovers(folder: Path) -> None:
    """Delete the temporary files a killed process left in a capture folder (one process at
    a time works on a capture: the run lock, one task per capture)."""
    if folder.is_dir():
        for tmp in folder.rglob(f".*{TMP_SUFFIX}"):
            with contextlib.suppress(OSError):
                tmp.unlink()


def write_products(folder: Path, rasters: dict[str, Any], files: dict[str, Any]) -> None:
    """Write a step's rasters (``<name>.tif``) and files (``<name>.json``), each atomically;
    on an error delete those this call wrote.

    Raises
    ------
    WriteFailed
        Naming the file the file system refused (a full disk).
    """
    targets = [(folder / f"{n}.tif", write_tiff, d) for n, d in rasters.items()]
    targets += [(folder / f"{n}.json", write_json, o) for n, o in files.items()]
    written: list[Path] = []
    try:
        for path, write, data in targets:
            try:
                write(path, data)
            except OSError as exc:
                raise WriteFailed(path, exc) from exc
            written.append(path)
    except BaseException:
        for path in written:
            with contextlib.suppress(OSError):
                path.unlink(missing_ok=True)
        raise
