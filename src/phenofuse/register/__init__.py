"""Multimodal registration onto the 800-nm master (docs/methods/registration.md, thesis Ch. VI).

Public API
----------
* :func:`register_capture` - every slave of a capture, by strategy, with QA and fusion;
* :func:`register_slave` - one slave with a chain of methods and automatic fall-back;
* the methods: :func:`register_features` (SIFT, SURF, ORB, A-KAZE), :func:`register_dft`,
  :func:`register_ecc`, :func:`register_bspline`, :func:`register_depth`
  (+ :func:`depth_from_points`), the DDTM from :mod:`phenofuse.calibrate.ddtm`;
* QA: :mod:`phenofuse.register.qa`; fusion: :mod:`phenofuse.register.fusion`.
"""

from phenofuse.params.registration import METHODS, RegistrationParams
from phenofuse.register.bspline import register_bspline
from phenofuse.register.depth import (
    depth_from_points,
    fill_depth_holes,
    master_to_slave,
    occlusion_mask,
    register_depth,
    reproject_depth,
)
from phenofuse.register.fusion import FusedProducts, common_zone, fuse
from phenofuse.register.methods import (
    MethodOutput,
    feature_availability,
    register_dft,
    register_ecc,
    register_features,
)
from phenofuse.register.rig import (
    Attempt,
    RegistrationResult,
    SlaveRegistration,
    canopy_distance,
    register_capture,
    register_slave,
)
from phenofuse.register.transform import (
    BlackImageError,
    BlurredImageError,
    MethodUnavailableError,
    RegistrationError,
    SlaveImageError,
    Transform,
)

__all__ = [
    "METHODS",
    "Attempt",
    "BlackImageError",
    "BlurredImageError",
    "FusedProducts",
    "MethodOutput",
    "MethodUnavailableError",
    "RegistrationError",
    "RegistrationParams",
    "RegistrationResult",
    "SlaveImageError",
    "SlaveRegistration",
    "Transform",
    "canopy_distance",
    "common_zone",
    "depth_from_points",
    "reproject_depth",
    "feature_availability",
    "fill_depth_holes",
    "fuse",
    "master_to_slave",
    "occlusion_mask",
    "register_bspline",
    "register_capture",
    "register_depth",
    "register_dft",
    "register_ecc",
    "register_features",
    "register_slave",
]
