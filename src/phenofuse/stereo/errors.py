"""Typed errors of the stereo stage.

The pipeline turns a :class:`StereoInputError` into a ``qc`` flag
(``stereo_<reason>``) and goes on with the traits that remain.
"""

from __future__ import annotations


class StereoInputError(ValueError):
    """The stereo pair cannot be processed.

    Attributes
    ----------
    reason : str
        Short machine-readable reason: ``missing_image``, ``bad_shape``,
        ``size_mismatch``, ``camera_mismatch``, ``blank_image``, ``not_horizontal``,
        ``swapped_pair``, ``no_matches``.
    """

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(f"{reason}: {message}")
        self.reason = reason
