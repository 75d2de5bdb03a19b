"""Local refinement: cubic B-spline with mutual information through itk-elastix.

The master is the fixed image, the slave pre-warped by the DDTM (or any global transform) the
moving image; elastix returns a transform from fixed (master) coordinates to moving
coordinates, which is turned into a dense displacement field with transformix and composed
with the global homography, so the slave is resampled only once.

Speed notes (measured on 2 cores, 1280 x 1024, see ``benchmarks/registration.py``):
elastix runs at a working resolution (``working_max_side_px``, default 640: half size for the
1280 x 1024 master) with the grid spacings kept in full-resolution px, and the displacement
field is upsampled back (bilinear, x factor);
elastix' own result image (a cubic B-spline resampling) is not needed and is skipped
(``WriteResultImage false`` + our single bilinear remap); threads are set once, globally,
through ``itk.MultiThreaderBase.SetGlobalDefaultNumberOfThreads`` because setting them on the
registration object segfaults (ITKElastix #295); the random-coordinate sampler with a few
thousand samples per iteration replaces the slow full-image sampling.
"""

from __future__ import annotations

import math
import os
import tempfile

import cv2
import numpy as np

from phenofuse.params.registration import BsplineParams
from phenofuse.register.methods import MethodOutput, prewarp
from phenofuse.register.transform import RegistrationError, Transform, apply_homography, normalise


def _itk():
    import itk

    return itk


def set_threads(threads: int) -> None:
    """Set the ITK thread count globally (the only safe way, ITKElastix #295), at most the
    process' limit ``ITK_GLOBAL_DEFAULT_NUMBER_OF_THREADS`` when it is set (a pipeline
    worker's share of the cores, :func:`phenofuse.pipeline.executors.limit_threads`)."""
    itk = _itk()
    cap = os.environ.get("ITK_GLOBAL_DEFAULT_NUMBER_OF_THREADS", "")
    n = int(threads)
    if cap.isdigit() and int(cap) > 0:
        n = min(n, int(cap))
    itk.MultiThreaderBase.SetGlobalDefaultNumberOfThreads(n)


def parameter_map(params: BsplineParams, schedule_px: list[int]):
    """Elastix parameter map of a multi-resolution B-spline with mutual information.

    Parameters
    ----------
    params
        B-spline parameters.
    schedule_px
        Grid spacing per resolution, coarse to final (px), e.g. ``[128, 64, 32, 16]``.

    Returns
    -------
    itk.ParameterObject
        Ready for :func:`itk.elastix_registration_method`.
    """
    itk = _itk()
    sched = [int(g) for g in schedule_px]
    if any(b > a for a, b in zip(sched, sched[1:], strict=False)) or min(sched) < 1:
        raise ValueError(f"grid schedule must decrease and stay >= 1 px, got {sched}")
    final = sched[-1]
    n = len(sched)
    pyr = [max(1, min(params.max_pyramid_factor, g // 16)) for g in sched]
    po = itk.ParameterObject.New()
    pm = po.GetDefaultParameterMap("bspline", n, float(final))
    pm["Metric"] = [params.metric]
    pm["NumberOfHistogramBins"] = [str(params.histogram_bins)]
    pm["FinalGridSpacingInPhysicalUnits"] = [str(float(final))]
    pm["GridSpacingSchedule"] = [str(g / final) for g in sched]
    pm["ImagePyramidSchedule"] = [str(f) for f in pyr for _ in range(2)]
    pm["NumberOfResolutions"] = [str(n)]
    pm["MaximumNumberOfIterations"] = [str(params.iterations)]
    pm["NumberOfSpatialSamples"] = [str(params.spatial_samples)]
    pm["ImageSampler"] = ["RandomCoordinate"]
    pm["NewSamplesEveryIteration"] = ["true"]
    pm["RandomSeed"] = [str(params.seed)]
    pm["FinalBSplineInterpolationOrder"] = ["1"]
    pm["WriteResultImage"] = ["false"]
    pm["ErodeMask"] = ["false"]
    pm["CheckNumberOfSamples"] = ["false"]
    po.AddParameterMap(pm)
    return po


def jacobian_determinant(dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
    """Jacobian determinant of ``p -> p + (dx, dy)(p)`` (float32, H x W); <= 0 is a fold."""
    dxx = np.gradient(dx, axis=1)
    dxy = np.gradient(dx, axis=0)
    dyx = np.gradient(dy, axis=1)
    dyy = np.gradient(dy, axis=0)
    return ((1.0 + dxx) * (1.0 + dyy) - dxy * dyx).astype(np.float32)


def working_factor(shape: tuple[int, int], max_side_px: int) -> int:
    """Integer downsampling bringing the longer side of ``shape`` to <= ``max_side_px``."""
    if max_side_px <= 0:
        return 1
    return max(1, math.ceil(max(shape) / max_side_px))


def _down(image: np.ndarray, factor: int) -> np.ndarray:
    if factor == 1:
        return image
    h, w = image.shape[:2]
    size = (max(1, round(w / factor)), max(1, round(h / factor)))
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA)


def register_bspline(
    master: np.ndarray,
    slave: np.ndarray,
    H_global: np.ndarray,
    params: BsplineParams | None = None,
    fine: bool = False,
    master_mask: np.ndarray | None = None,
) -> MethodOutput:
    """B-spline / mutual-information refinement of a global transform (elastix).

    Parameters
    ----------
    master
        Master image, H x W.
    slave
        Slave image, H_s x W_s (x C).
    H_global
        Starting homography slave -> master (DDTM at the canopy distance, or ECC).
    params
        B-spline parameters (schedules, metric, iterations, masks, threads).
    fine
        Use ``params.fine_grid_schedule_px`` (down to 2 px) instead of the default schedule.
    master_mask
        Optional boolean mask of master pixels the metric may use (e.g. dilated plant mask).

    Returns
    -------
    MethodOutput
        Dense transform (its ``H`` is ``H_global``); metrics ``min_jacobian``,
        ``max_jacobian``, ``fold_fraction``, ``max_displacement_px``,
        ``mean_displacement_px``, ``p95_displacement_px`` (master px on top of the global
        part), ``final_grid_px`` (full-resolution px),
        ``working_factor`` (downsampling elastix ran at).

    Raises
    ------
    RegistrationError
        Elastix failed (e.g. too few samples inside the masks).
    """
    p = params or BsplineParams()
    itk = _itk()
    set_threads(p.threads)
    shape = master.shape[:2]
    pw = prewarp(slave, H_global, shape)
    valid = np.isfinite(pw)
    if valid.mean() < 0.2:
        raise RegistrationError("bspline: the pre-warped slave covers < 20 % of the master")
    schedule = p.fine_grid_schedule_px if fine else p.grid_schedule_px
    f = working_factor(shape, p.working_max_side_px)
    if f > 1:
        # grids stay the same in full-resolution px (at least 1 working px)
        schedule = [max(1, round(g / f)) for g in schedule]
    fixed = itk.GetImageFromArray(np.ascontiguousarray(_down(normalise(master), f)))
    moving_arr = _down(normalise(pw, valid), f)
    moving = itk.GetImageFromArray(np.ascontiguousarray(moving_arr))
    po = parameter_map(p, schedule)
    kwargs = {}
    if p.use_masks:
        fmask = np.isfinite(np.asarray(master, dtype=np.float32)) if master.ndim == 2 else None
        if master_mask is not None:
            fmask = master_mask if fmask is None else (fmask & master_mask)
        fmask = valid if fmask is None else (fmask & valid)
        # a working pixel is inside a mask only when all its full-resolution pixels are
        fm = _down(fmask.astype(np.float32), f) > 0.999
        mm = _down(valid.astype(np.float32), f) > 0.999
        kwargs["fixed_mask"] = itk.GetImageFromArray(np.ascontiguousarray(fm.astype(np.uint8)))
        kwargs["moving_mask"] = itk.GetImageFromArray(np.ascontiguousarray(mm.astype(np.uint8)))
    try:
        _, result = itk.elastix_registration_method(
            fixed, moving, parameter_object=po, log_to_console=False, **kwargs
        )
        # transformix writes deformationField.nii into its output folder: a private one, so
        # runs never litter the working directory nor race on one file between workers
        with tempfile.TemporaryDirectory(prefix="phenofuse-transformix-") as tmp:
            field = itk.transformix_deformation_field(moving, result, output_directory=tmp)
    except Exception as exc:  # elastix raises plain RuntimeError / itk exceptions
        raise RegistrationError(
            f"bspline: elastix failed: {str(exc).splitlines()[0][:200]}"
        ) from exc
    disp = np.asarray(itk.GetArrayFromImage(field), dtype=np.float32)
    h, w = shape
    if f > 1:
        # working px -> full-resolution px; cv2's half-pixel convention keeps pixel centres
        disp = cv2.resize(disp, (w, h), interpolation=cv2.INTER_LINEAR) * float(f)
    dx, dy = np.ascontiguousarray(disp[..., 0]), np.ascontiguousarray(disp[..., 1])
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    # master px -> pre-warped px (p + D(p)) -> slave px (inverse of the global homography)
    pts = np.column_stack([(xs + dx).ravel(), (ys + dy).ravel()])
    sp = apply_homography(np.linalg.inv(H_global), pts).astype(np.float32)
    map_x = sp[:, 0].reshape(h, w)
    map_y = sp[:, 1].reshape(h, w)
    jac = jacobian_determinant(dx, dy)
    inside = valid
    mag = np.hypot(dx, dy)
    metrics = {
        "min_jacobian": float(jac[inside].min()) if np.any(inside) else float("nan"),
        "max_jacobian": float(jac[inside].max()) if np.any(inside) else float("nan"),
        "fold_fraction": float((jac[inside] <= 0).mean()) if np.any(inside) else float("nan"),
        "max_displacement_px": float(mag[inside].max()) if np.any(inside) else float("nan"),
        "mean_displacement_px": float(mag[inside].mean()) if np.any(inside) else float("nan"),
        "p95_displacement_px": (
            float(np.percentile(mag[inside], 95)) if np.any(inside) else float("nan")
        ),
        "final_grid_px": float(schedule[-1] * f),
        "working_factor": float(f),
    }
    return MethodOutput(Transform.from_maps(map_x, map_y, H_global), metrics)
