"""Ear detector interface and the adapter registry.

Like SAHI's ``DetectionModel`` (``sahi/models/base.py``) and ``AutoDetectionModel``
(``sahi/auto_model.py``): a framework adapter subclasses :class:`EarDetector`, registers itself
under a name with :func:`register_detector`, and :func:`make_detector` builds the one named in
:class:`~phenofuse.params.ears.EarParams` (``adapter``, ``model_path``). A model trained
elsewhere plugs in through the configuration; a new framework plugs in with one class.

Boxes everywhere in this package are float64 arrays ``(N, 5)``: ``x0, y0, x1, y1, score`` in
pixels of the image given to the detector (x = column, y = row, corners at pixel edges so a box
covering columns 0..9 is ``x0 = 0, x1 = 10``), sorted by descending score.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import numpy as np

from phenofuse.params.ears import EarParams

__all__ = [
    "EarDetector",
    "EarImageError",
    "EarModelError",
    "available_detectors",
    "check_image",
    "empty_boxes",
    "make_detector",
    "register_detector",
]


class EarModelError(RuntimeError):
    """A detector model that cannot be used (missing, unreadable, unexpected output).

    Attributes
    ----------
    path : str or None
        The model file concerned.
    """

    def __init__(self, message: str, path: str | Path | None = None):
        self.path = None if path is None else str(path)
        super().__init__(f"{self.path}: {message}" if self.path else message)


class EarImageError(ValueError):
    """An input image that cannot be used (unreadable, empty, wrong shape or dtype).

    Attributes
    ----------
    path : str or None
        The image file concerned (None for an in-memory array).
    """

    def __init__(self, message: str, path: str | Path | None = None):
        self.path = None if path is None else str(path)
        super().__init__(f"{self.path}: {message}" if self.path else message)


def empty_boxes() -> np.ndarray:
    """An empty ``(0, 5)`` float64 box array."""
    return np.zeros((0, 5), np.float64)


def check_image(image: np.ndarray) -> np.ndarray:
    """Validate an 8-bit RGB image for a detector.

    Parameters
    ----------
    image : numpy.ndarray
        uint8 H x W x 3, RGB order.

    Returns
    -------
    numpy.ndarray
        The same image, C-contiguous.

    Raises
    ------
    EarImageError
        Not a non-empty uint8 H x W x 3 array.
    """
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.shape[0] < 1 or image.shape[1] < 1:
        raise EarImageError(f"expected an RGB image H x W x 3, got shape {image.shape}")
    if image.dtype != np.uint8:
        raise EarImageError(f"expected uint8 RGB (see ears.to_uint8), got {image.dtype}")
    return np.ascontiguousarray(image)


class EarDetector(ABC):
    """Base of every ear detector adapter.

    Subclasses implement :meth:`propose` (box candidates before non-maximum suppression) and
    may override :meth:`predict` when the framework does its own suppression.

    Parameters
    ----------
    params : EarParams
        Stage parameters (confidence and IoU thresholds, ``max_det``...).
    """

    #: Registry name, set by :func:`register_detector`.
    name: str = ""

    def __init__(self, params: EarParams | None = None):
        self.params = params if params is not None else EarParams()

    @abstractmethod
    def propose(self, image: np.ndarray) -> np.ndarray:
        """Box candidates of one image, before non-maximum suppression.

        Parameters
        ----------
        image : numpy.ndarray
            uint8 H x W x 3 RGB.

        Returns
        -------
        numpy.ndarray
            float64 ``(N, 5)`` ``x0, y0, x1, y1, score`` in pixels of ``image``, scores at
            least ``params.conf_threshold``, at most ``params.max_candidates`` rows, sorted by
            descending score.
        """

    #: Whether :meth:`propose_with_mask` returns an ear-probability map.
    has_mask: bool = False

    def propose_with_mask(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Box candidates and the ear probability of one image.

        Returns
        -------
        boxes : numpy.ndarray
            As :meth:`propose`.
        prob : numpy.ndarray or None
            float32 H x W ear probability in pixels of ``image``; None when the model has no
            mask output (the default).
        """
        return self.propose(image), None

    def predict(self, image: np.ndarray) -> np.ndarray:
        """Final ear boxes of one image.

        Parameters
        ----------
        image : numpy.ndarray
            uint8 H x W x 3 RGB.

        Returns
        -------
        numpy.ndarray
            float64 ``(N, 5)`` ``x0, y0, x1, y1, score`` in pixels of ``image``, after NMS at
            ``params.iou_threshold``, at most ``params.max_det`` rows, by descending score.
        """
        from phenofuse.ears.merge import nms

        boxes = self.propose(image)
        return nms(boxes, self.params.iou_threshold, self.params.max_det)

    def predict_with_mask(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """:meth:`predict`'s boxes (from :meth:`propose_with_mask`) and the ear probability."""
        from phenofuse.ears.merge import nms

        boxes, prob = self.propose_with_mask(image)
        return nms(boxes, self.params.iou_threshold, self.params.max_det), prob

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


_REGISTRY: dict[str, type[EarDetector]] = {}
T = TypeVar("T", bound=type[EarDetector])


def register_detector(name: str) -> Callable[[T], T]:
    """Class decorator registering an :class:`EarDetector` adapter under ``name``.

    The class is built by :func:`make_detector` as ``cls(params)`` and must read its model
    file from ``params.model_path``.
    """

    def decorate(cls: T) -> T:
        if not (isinstance(cls, type) and issubclass(cls, EarDetector)):
            raise TypeError(f"{cls!r} is not an EarDetector subclass")
        if name in _REGISTRY and _REGISTRY[name] is not cls:
            raise ValueError(f"detector adapter {name!r} already registered")
        cls.name = name
        _REGISTRY[name] = cls
        return cls

    return decorate


def available_detectors() -> list[str]:
    """Names of the registered detector adapters, sorted."""
    import phenofuse.ears.onnx_yolo  # noqa: F401  (registers the built-in adapters)

    return sorted(_REGISTRY)


def make_detector(params: EarParams) -> EarDetector:
    """Build the detector named by ``params.adapter``.

    Parameters
    ----------
    params : EarParams
        ``adapter`` (registry name) and ``model_path`` among others.

    Returns
    -------
    EarDetector

    Raises
    ------
    EarModelError
        Unknown adapter, no model configured, or a model file that does not load (the
        message names the file).
    """
    names = available_detectors()
    if params.adapter not in _REGISTRY:
        raise EarModelError(f"unknown ear detector adapter {params.adapter!r}; known: {names}")
    return _REGISTRY[params.adapter](params)
