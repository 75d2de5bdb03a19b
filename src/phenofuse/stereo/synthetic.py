"""Textured planar scenes rendered into calibrated cameras (ground truth for stereo checks).

A scene is a list of textured parallelograms (:class:`Patch`): a ground plane, box faces,
slanted planes. Each pixel's viewing ray (lens distortion included) is intersected with
every patch; the nearest hit gives the pixel's colour (a band-limited random texture
sampled in the patch's own metric coordinates, so both cameras see the same surface
pattern), its 3-D point and its label. Used by the tests and benchmarks of the stereo stage;
the campaign simulator builds full canopies separately.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from phenofuse.geometry import PinholeCamera


@dataclass(frozen=True)
class Patch:
    """A textured parallelogram ``origin + a * u + b * v``, ``a, b`` in [0, 1].

    Attributes
    ----------
    origin, u, v : numpy.ndarray
        Corner and edge vectors in the rig frame (m).
    color : tuple of float
        Linear RGB albedo (0-1) multiplied by the texture.
    label : int
        Label written in the label map (0 is reserved for "no hit").
    texture_offset : tuple of float
        Offset (m) of the patch in the texture tile, so patches look different.
    """

    origin: np.ndarray
    u: np.ndarray
    v: np.ndarray
    color: tuple[float, float, float]
    label: int
    texture_offset: tuple[float, float] = (0.0, 0.0)


def random_texture(size: int = 1024, seed: int = 0) -> np.ndarray:
    """Band-limited random texture tile in [0.15, 1] (float32 ``size x size``, periodic).

    Sum of Gaussian-filtered white noise at three scales (2, 6 and 20 texels).
    """
    rng = np.random.default_rng(seed)
    tex = np.zeros((size, size), np.float64)
    freq = np.fft.fftfreq(size)
    f2 = freq[:, None] ** 2 + freq[None, :] ** 2
    for sigma, weight in ((2.0, 0.5), (6.0, 0.3), (20.0, 0.2)):
        spectrum = np.fft.fft2(rng.standard_normal((size, size)))
        # Gaussian filter applied in the Fourier domain: periodic by construction
        blurred = np.fft.ifft2(spectrum * np.exp(-2.0 * (np.pi * sigma) ** 2 * f2)).real
        tex += weight * blurred / blurred.std()
    tex = (tex - tex.min()) / (tex.max() - tex.min())
    return (0.15 + 0.85 * tex).astype(np.float32)


def box_patches(
    center_xy: tuple[float, float],
    size_xy: tuple[float, float],
    top_height: float,
    ground_z: float,
    label: int,
    color: tuple[float, float, float],
    side_label: int,
    texture_offset: tuple[float, float] = (0.0, 0.0),
) -> list[Patch]:
    """Top and four vertical sides of an axis-aligned box standing on the ground.

    The rig frame's z axis points down to the ground (nadir pod): the top lies at
    ``z = ground_z - top_height``.
    """
    cx, cy = center_xy
    sx, sy = size_xy
    zt = ground_z - top_height
    o = np.array([cx - sx / 2, cy - sy / 2, zt])
    ex, ey, ez = np.array([sx, 0, 0.0]), np.array([0, sy, 0.0]), np.array([0, 0, top_height])
    ox, oy = texture_offset
    side = tuple(0.7 * c for c in color)
    return [
        Patch(o, ex, ey, color, label, (ox, oy)),
        Patch(o, ex, ez, side, side_label, (ox + 0.3, oy)),
        Patch(o + ey, ex, ez, side, side_label, (ox + 0.31, oy + 0.1)),
        Patch(o, ey, ez, side, side_label, (ox + 0.32, oy + 0.2)),
        Patch(o + ex, ey, ez, side, side_label, (ox + 0.33, oy + 0.3)),
    ]


def slanted_patch(
    center: tuple[float, float, float],
    size: tuple[float, float],
    slope_deg: float,
    label: int,
    color: tuple[float, float, float],
    texture_offset: tuple[float, float] = (0.0, 0.0),
) -> Patch:
    """A rectangle tilted by ``slope_deg`` about the rig's x axis, centred on ``center``.

    Its normal makes the angle ``slope_deg`` with the vertical (z axis).
    """
    s = np.radians(slope_deg)
    u = np.array([size[0], 0.0, 0.0])
    v = size[1] * np.array([0.0, np.cos(s), np.sin(s)])
    origin = np.asarray(center, float) - u / 2 - v / 2
    return Patch(origin, u, v, color, label, texture_offset)


def _rays(camera: PinholeCamera) -> np.ndarray:
    """float32 ``H x W x 3`` unit viewing rays (rig frame) of every pixel centre."""
    H, W = camera.height, camera.width
    if camera.has_distortion:
        ys, xs = np.mgrid[0:H, 0:W].astype(np.float32)
        pix = np.stack([xs, ys], axis=-1).reshape(-1, 1, 2)
        xy = cv2.undistortPoints(pix, camera.K, camera.dist).reshape(H, W, 2)
        x, y = xy[..., 0], xy[..., 1]
    else:
        x = ((np.arange(W, dtype=np.float32) - camera.K[0, 2]) / camera.K[0, 0])[None, :]
        y = ((np.arange(H, dtype=np.float32) - camera.K[1, 2]) / camera.K[1, 1])[:, None]
        x, y = np.broadcast_to(x, (H, W)), np.broadcast_to(y, (H, W))
    inv = 1.0 / np.sqrt(x * x + y * y + 1.0)
    R = camera.R.astype(np.float32)
    rays = np.empty((H, W, 3), np.float32)
    for i in range(3):
        rays[..., i] = (R[i, 0] * x + R[i, 1] * y + R[i, 2]) * inv
    return rays


def render(
    camera: PinholeCamera,
    patches: list[Patch],
    texture: np.ndarray,
    texel_m: float = 0.25e-3,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Render textured patches into a camera by per-pixel ray-plane intersection.

    Each patch is only intersected with the rays inside the bounding box of its projected
    corners (plus a margin for lens distortion), so small objects cost little.

    Parameters
    ----------
    camera
        The camera (lens distortion is honoured: rays come from undistorted pixels).
    patches
        Scene patches.
    texture
        Periodic float32 texture tile (see :func:`random_texture`).
    texel_m
        Size of one texel on the surfaces (m).

    Returns
    -------
    image : numpy.ndarray
        float32 ``H x W x 3`` linear RGB (0-1), 0 where no patch is hit.
    points : numpy.ndarray
        float64 ``H x W x 3`` rig-frame points hit (m), NaN where none.
    labels : numpy.ndarray
        int32 ``H x W`` label of the surface seen (0 = none).
    """
    H, W = camera.height, camera.width
    rays = _rays(camera)
    best_t = np.full((H, W), np.inf, np.float32)
    best_k = np.full((H, W), -1, np.int32)
    tex_u = np.zeros((H, W), np.float32)
    tex_v = np.zeros((H, W), np.float32)
    size = texture.shape[0]
    margin = 4 + (40 if camera.has_distortion else 0)
    for k, p in enumerate(patches):
        corners = np.array([p.origin, p.origin + p.u, p.origin + p.v, p.origin + p.u + p.v])
        px = camera.project(corners)
        if np.all(np.isfinite(px)):
            x0 = int(np.clip(np.floor(px[:, 0].min()) - margin, 0, W))
            x1 = int(np.clip(np.ceil(px[:, 0].max()) + margin + 1, 0, W))
            y0 = int(np.clip(np.floor(px[:, 1].min()) - margin, 0, H))
            y1 = int(np.clip(np.ceil(px[:, 1].max()) + margin + 1, 0, H))
        else:
            x0, x1, y0, y1 = 0, W, 0, H
        if x1 <= x0 or y1 <= y0:
            continue
        d = rays[y0:y1, x0:x1]
        n = np.cross(p.u, p.v).astype(np.float32)
        G = np.array([[p.u @ p.u, p.u @ p.v], [p.u @ p.v, p.v @ p.v]])
        Ginv = np.linalg.inv(G)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.float32((p.origin - camera.C) @ n) / (d @ n)
            rel = (camera.C - p.origin).astype(np.float32) + t[..., None] * d
            ru, rv = rel @ p.u.astype(np.float32), rel @ p.v.astype(np.float32)
            a = Ginv[0, 0] * ru + Ginv[0, 1] * rv
            b = Ginv[1, 0] * ru + Ginv[1, 1] * rv
            hit = (t > 1e-6) & (a >= 0) & (a <= 1) & (b >= 0) & (b <= 1)
        bt = best_t[y0:y1, x0:x1]
        hit &= t < bt
        bt[hit] = t[hit]
        best_k[y0:y1, x0:x1][hit] = k
        lu, lv = np.linalg.norm(p.u), np.linalg.norm(p.v)
        tex_u[y0:y1, x0:x1][hit] = np.mod((a[hit] * lu + p.texture_offset[0]) / texel_m, size)
        tex_v[y0:y1, x0:x1][hit] = np.mod((b[hit] * lv + p.texture_offset[1]) / texel_m, size)
    hit = best_k >= 0
    points = camera.C + np.where(hit, best_t, np.nan)[..., None] * rays.astype(np.float64)
    val = cv2.remap(texture, tex_u, tex_v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    colors = np.array([p.color for p in patches] + [(0.0, 0.0, 0.0)], np.float32)
    labels_of = np.array([p.label for p in patches] + [0], np.int32)
    image = val[..., None] * colors[best_k]
    labels = labels_of[best_k]
    return image.astype(np.float32), points, labels


def to_digital_numbers(
    image: np.ndarray,
    bit_depth: int = 12,
    exposure: float = 0.8,
    blur_px: float = 0.6,
    noise_dn: float = 2.0,
    seed: int = 0,
) -> np.ndarray:
    """Camera digital numbers from a linear rendering: optics blur, scaling, noise, rounding.

    Parameters
    ----------
    image
        float32 linear image (0-1), ``H x W`` or ``H x W x C``.
    bit_depth
        Output bits per sample (uint8 for <= 8, else uint16).
    exposure
        Share of full scale reached by a value of 1.
    blur_px
        Gaussian blur sigma (px) standing for the lens point-spread function; 0 = none.
    noise_dn
        Standard deviation of the additive Gaussian noise (DN).
    seed
        Noise seed.

    Returns
    -------
    numpy.ndarray
        uint8 or uint16 image of the same shape.
    """
    img = np.asarray(image, np.float32)
    if blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_px)
    full = 2**bit_depth - 1
    rng = np.random.default_rng(seed)
    dn = img * exposure * full + rng.normal(0.0, noise_dn, img.shape).astype(np.float32)
    dtype = np.uint8 if bit_depth <= 8 else np.uint16
    return np.clip(np.rint(dn), 0, full).astype(dtype)


#: Labels of :func:`demo_scene`.
SOIL, BOX_LOW, BOX_HIGH, SLOPE_30, SLOPE_45, BOX_SIDE = 1, 2, 3, 4, 5, 9
#: Slope (deg) and top height (m) of the objects of :func:`demo_scene`.
DEMO_SLOPES = {SLOPE_30: 30.0, SLOPE_45: 45.0, BOX_LOW: 0.0, BOX_HIGH: 0.0}
PLANT_COLOR = (0.25, 0.55, 0.15)
SOIL_COLOR = (0.45, 0.35, 0.25)


def demo_scene(ground_distance_m: float = 1.6) -> list[Patch]:
    """Ground plane, two boxes (tops 0.30 and 0.50 m high) and two slanted planes (30° and
    45°, centres 0.35 and 0.25 m high), seen by a nadir pod ``ground_distance_m`` above the
    ground (rig z axis pointing down). Objects are green ("plant"), the ground brown."""
    D = ground_distance_m
    patches = [
        Patch(
            np.array([-3.0, -3.0, D]),
            np.array([6.0, 0, 0]),
            np.array([0, 6.0, 0]),
            SOIL_COLOR,
            SOIL,
        )
    ]
    patches += box_patches(
        (-0.35, -0.2), (0.25, 0.2), 0.30, D, BOX_LOW, PLANT_COLOR, BOX_SIDE, (0.1, 0.2)
    )
    patches += box_patches(
        (0.3, 0.22), (0.22, 0.2), 0.50, D, BOX_HIGH, PLANT_COLOR, BOX_SIDE, (0.2, 0.1)
    )
    patches += [
        slanted_patch(
            (0.3, -0.22, D - 0.35), (0.25, 0.25), 30.0, SLOPE_30, PLANT_COLOR, (0.05, 0.3)
        ),
        slanted_patch(
            (-0.3, 0.22, D - 0.25), (0.25, 0.25), 45.0, SLOPE_45, PLANT_COLOR, (0.33, 0.4)
        ),
    ]
    return patches


def thesis_pair(
    distortion: bool = True, misalignment: bool = True
) -> tuple[PinholeCamera, PinholeCamera]:
    """The thesis' RGB pair: 2560 x 2048 px, 16 mm lens (HFOV 44.3°), baseline 50 mm.

    With ``misalignment`` the right camera is slightly rotated (0.2°, -0.3°, 0.15°), offset
    0.5 mm vertically and has a 0.2 % longer focal length, and both lenses carry mild barrel
    distortion when ``distortion`` is set: rectification then has real work to do.
    """
    from phenofuse.geometry import rotation_matrix

    W, H = 2560, 2048
    f = (W / 2) / np.tan(np.radians(44.3 / 2))
    K = np.array([[f, 0, W / 2 - 3.5], [0, f, H / 2 + 2.0], [0, 0, 1.0]])
    dist = np.array([-0.04, 0.01, 0, 0, 0.0]) if distortion else np.zeros(5)
    left = PinholeCamera("rgb_left", W, H, K, dist, np.eye(3), np.array([-0.025, 0.0, 0.0]))
    if misalignment:
        K2 = K.copy()
        K2[0, 0] *= 1.002
        K2[1, 1] *= 1.002
        right = PinholeCamera(
            "rgb_right",
            W,
            H,
            K2,
            0.9 * dist,
            rotation_matrix([0.2, -0.3, 0.15]),
            np.array([0.025, 0.0005, 0.0]),
        )
    else:
        right = PinholeCamera("rgb_right", W, H, K, dist, np.eye(3), np.array([0.025, 0.0, 0.0]))
    return left, right
