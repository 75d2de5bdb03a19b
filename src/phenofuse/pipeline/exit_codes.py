"""Exit status of ``phenofuse run`` (and of ``validate`` and ``analyse``, which use the
first ones); README.md and docs/architecture.md list them for users."""

from __future__ import annotations

#: Every capture succeeded.
EXIT_OK = 0
#: A capture failed or was partial, or a manifest row was rejected (the others are written).
EXIT_SOME_FAILED = 1
#: The campaign is invalid, or the ``--scheduler`` cannot be used: nothing was run.
EXIT_INVALID = 2
#: Another command holds the campaign's lock (:mod:`phenofuse.pipeline.lock`): nothing ran.
EXIT_LOCKED = 3
#: The Dask scheduler was lost during the run: finished captures are kept, a rerun resumes.
EXIT_ABORTED = 4
