"""One quality-control record type, built where a problem is found.

A :class:`Qc` says what happened (``message``), what to do about it (``fix``), how bad it is
(``severity``) and gives a short machine-readable ``code`` that flags the traits it touches
(``traits.qc`` column, ``qc`` table ``reason`` column).  Stages return them; the pipeline
stores them as they are.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import asdict, dataclass
from typing import Literal

Severity = Literal["info", "warning", "error"]


@dataclass(frozen=True)
class Qc:
    """One problem met while processing a capture.

    Attributes
    ----------
    code : str
        Short code, ``kind`` or ``kind:detail`` (``saturated:ms800``); it flags the traits of
        the step that met it.
    message : str
        One sentence: what happened, in the user's terms (file, sensor, value).
    severity : str
        ``"error"`` (the step could not produce its results), ``"warning"`` (results made,
        flagged) or ``"info"``.
    fix : str
        What the user can do (a key to set, a file to check), or ``""``.
    traits : tuple of str
        The traits of the step it concerns (``("leaf_angle_mean",)``); empty: every trait
        of the step.
    """

    code: str
    message: str
    severity: Severity = "warning"
    fix: str = ""
    traits: tuple[str, ...] = ()

    def as_dict(self) -> dict:
        """The record as a JSON-serialisable dict (``code, message, severity, fix`` and,
        when it concerns only some traits, ``traits``)."""
        d = asdict(self)
        if self.traits:
            d["traits"] = list(self.traits)
        else:
            del d["traits"]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> Qc:
        """Inverse of :meth:`as_dict`."""
        return cls(
            d["code"],
            d["message"],
            d.get("severity", "warning"),
            d.get("fix", ""),
            tuple(d.get("traits", ())),
        )

    def concerns(self, trait: str) -> bool:
        """Whether the record flags ``trait`` (a trait of the step that met it)."""
        return not self.traits or trait in self.traits

    def __str__(self) -> str:
        fix = f" (fix: {self.fix})" if self.fix else ""
        return f"{self.code}: {self.message}{fix}"


def codes(records: Iterable[Qc]) -> list[str]:
    """The codes of some records, in order, without repeats."""
    return list(dict.fromkeys(q.code for q in records))
