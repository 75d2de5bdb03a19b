"""A small analytic 3-D scene for testing and benchmarking registration.

Textured ground at 1.6 m below the rig plus raised textured boxes ("plants", 0.3-0.8 m high),
rendered into any :class:`~phenofuse.geometry.PinholeCamera` by per-pixel ray-plane
intersection, so the true master -> slave correspondence of every pixel is known.  Band
responses make the cameras multispectral-like (plants dark in the visible, bright in the
NIR; soil the other way round; thermal: cool plants on warm soil).  The project's simulator
(``phenofuse.simulate``) is the full digital twin; this module only serves the registration
tests and ``benchmarks/registration.py``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from phenofuse.geometry import PinholeCamera, rotation_matrix

#: Reflectance of (soil, plant top, plant side) per band (nm); "thermal" is in °C.
BAND_RESPONSE = {
    490: (0.12, 0.04, 0.03),
    550: (0.15, 0.10, 0.07),
    680: (0.20, 0.04, 0.03),
    720: (0.22, 0.28, 0.20),
    800: (0.25, 0.55, 0.40),
    900: (0.27, 0.58, 0.42),
}
THERMAL_RESPONSE = (35.0, 24.0, 26.0)

#: Rig of the thesis layout (positions in m relative to the master, rotations in deg).
DEFAULT_LAYOUT = {
    "ms490": ((-0.040, -0.035, 0.0), (0.3, -0.2, 0.4)),
    "ms550": ((0.000, -0.035, 0.0), (-0.2, 0.3, -0.3)),
    "ms680": ((0.040, -0.035, 0.0), (0.2, 0.2, 0.2)),
    "ms720": ((-0.040, 0.000, 0.0), (-0.3, -0.1, 0.5)),
    "ms900": ((0.040, 0.000, 0.0), (0.1, -0.3, -0.4)),
    "rgb_left": ((-0.070, 0.045, 0.005), (0.4, 0.3, 0.6)),
    "thermal": ((0.060, 0.045, 0.005), (-0.4, 0.4, -0.5)),
}


@dataclass(frozen=True)
class Box:
    """A raised box in the rig frame: footprint [x0, x1] x [y0, y1] (m), top at depth ``top``."""

    x0: float
    x1: float
    y0: float
    y1: float
    top: float


@dataclass
class Scene:
    """Ground plane + boxes + textures.

    Attributes
    ----------
    ground_depth : float
        Depth of the ground below the master camera (m).
    boxes : list[Box]
        Raised boxes.
    textures : numpy.ndarray
        2 x T x T float32 texture fields in [0.5, 1.5] (two fields mixed per band).
    texture_res : float
        Texture pixel size (m).
    origin : tuple[float, float]
        World (X, Y) of texture pixel (0, 0) (m).
    """

    ground_depth: float
    boxes: list[Box]
    textures: np.ndarray
    texture_res: float
    origin: tuple[float, float]


def make_scene(
    seed: int = 0,
    ground_depth: float = 1.6,
    n_boxes: int = 10,
    heights: tuple[float, float] = (0.3, 0.8),
    extent_m: tuple[float, float] = (1.5, 1.2),
    texture_res: float = 0.0015,
) -> Scene:
    """Random scene: ``n_boxes`` boxes 8-25 cm wide, heights in ``heights`` (m)."""
    rng = np.random.default_rng(seed)
    ex, ey = extent_m
    boxes = []
    for _ in range(n_boxes):
        w, h = rng.uniform(0.08, 0.25, 2)
        cx = rng.uniform(-0.4 * ex, 0.4 * ex)
        cy = rng.uniform(-0.4 * ey, 0.4 * ey)
        boxes.append(
            Box(
                cx - w / 2, cx + w / 2, cy - h / 2, cy + h / 2, ground_depth - rng.uniform(*heights)
            )
        )
    n = int(max(ex, ey) * 1.6 / texture_res)
    tex = np.empty((2, n, n), np.float32)
    for i in range(2):
        t = np.zeros((n, n), np.float32)
        for sigma, weight in ((1.5, 1.0), (4.0, 1.0), (12.0, 1.5)):
            t += (
                weight
                * cv2.GaussianBlur(rng.standard_normal((n, n)).astype(np.float32), (0, 0), sigma)
                * sigma
            )
        t = (t - t.mean()) / (t.std() + 1e-9)
        tex[i] = np.clip(1.0 + 0.25 * t, 0.3, 1.7)
    half = n * texture_res / 2
    return Scene(ground_depth, boxes, tex, texture_res, (-half, -half))


def make_rig(
    scale: float = 1.0, layout: dict | None = None, names: list[str] | None = None
) -> dict[str, PinholeCamera]:
    """Cameras of the synthetic rig: master ``ms800`` (1280 x 1024, HFOV 38.26°) and slaves.

    Parameters
    ----------
    scale
        Image size factor (0.5 -> 640 x 512 multispectral images), intrinsics scaled with it.
    layout
        ``{name: ((x, y, z) m, (rx, ry, rz) deg)}``; default :data:`DEFAULT_LAYOUT`.
    names
        Subset of slave names to build (default: all of the layout).
    """
    layout = layout or DEFAULT_LAYOUT
    names = list(layout) if names is None else names
    specs = {
        "mono": (1280, 1024, 38.26),
        # the RGB camera after the 2 x 2 binning of docs/methods/stereo.md#binning
        "rgb": (1280, 1024, 44.3),
        "thermal": (640, 480, 33.0),
    }

    def cam(name, pos, rot):
        kind = (
            "thermal" if name.startswith("thermal") else "rgb" if name.startswith("rgb") else "mono"
        )
        w0, h0, hfov = specs[kind]
        w, h = int(round(w0 * scale)), int(round(h0 * scale))
        f = w / 2 / np.tan(np.radians(hfov) / 2)
        K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
        return PinholeCamera(
            name, w, h, K, np.zeros(5), rotation_matrix(rot), np.asarray(pos, float)
        )

    rig = {"ms800": cam("ms800", (0, 0, 0), (0, 0, 0))}
    for n in names:
        rig[n] = cam(n, *layout[n])
    return rig


def _sample(tex: np.ndarray, scene: Scene, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    u = ((a - scene.origin[0]) / scene.texture_res).astype(np.float32)
    v = ((b - scene.origin[1]) / scene.texture_res).astype(np.float32)
    return cv2.remap(tex, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


def trace(scene: Scene, camera: PinholeCamera) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel ray casting: rig-frame hit points (H x W x 3, m) and material (H x W int8).

    Material: 0 ground, 1 box top, 2 box side.
    """
    pts, mat = _trace_dirs(scene, camera.C, camera.rays(camera.pixel_grid()))
    return pts.reshape(camera.height, camera.width, 3), mat.reshape(camera.height, camera.width)


def trace_pixels(
    scene: Scene, camera: PinholeCamera, pixels: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Ray casting of given pixel positions (N x 2): hit points (N x 3) and materials (N,)."""
    return _trace_dirs(scene, camera.C, camera.rays(pixels))


def render(
    scene: Scene,
    camera: PinholeCamera,
    band: int | str,
    rng: np.random.Generator | None = None,
    noise: float = 2.0,
    full_scale: float = 1023.0,
    traced: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Render one camera.

    Parameters
    ----------
    scene, camera
        Scene and camera.
    band
        Band centre (nm, key of :data:`BAND_RESPONSE`), ``"thermal"`` or ``"rgb"``.
    rng, noise
        Additive Gaussian noise (DN, or °C / 10 for thermal).
    full_scale
        Largest DN (10-bit default); DN = reflectance x texture x 0.8 full scale.
    traced
        Output of :func:`trace` for this camera, when already computed.

    Returns
    -------
    image : numpy.ndarray
        uint16 DN (H x W, or H x W x 3 for rgb), float32 °C for thermal.
    depth : numpy.ndarray
        float32 H x W depth of each pixel along the camera's optical axis (m).
    """
    rng = rng or np.random.default_rng(0)
    pts, mat = traced if traced is not None else trace(scene, camera)
    X, Y, Z = pts[..., 0], pts[..., 1], pts[..., 2]
    # texture coordinates: ground / tops by (X, Y); sides by the along-wall coordinate and Z
    a = np.where(mat == 2, X + Y, X)
    b = np.where(mat == 2, Z, Y)
    t0 = _sample(scene.textures[0], scene, a, b)
    t1 = _sample(scene.textures[1], scene, a, b)
    depth = camera.to_camera(pts.reshape(-1, 3))[:, 2].reshape(mat.shape).astype(np.float32)

    def band_image(key):
        if key == "thermal":
            resp, w, gain = THERMAL_RESPONSE, 0.5, None
        else:
            resp, w, gain = BAND_RESPONSE[key], 0.3 + 0.5 * (key - 490) / 410.0, 0.8 * full_scale
        tex = w * t0 + (1 - w) * t1
        base = np.choose(mat, resp).astype(np.float32)
        if gain is None:
            return (base + 2.0 * (tex - 1.0) + rng.normal(0, noise / 10, mat.shape)).astype(
                np.float32
            )
        val = base * tex * gain + rng.normal(0, noise, mat.shape)
        return np.clip(np.rint(val), 0, full_scale).astype(np.uint16)

    if band == "rgb":
        img = np.stack([band_image(k) for k in (680, 550, 490)], axis=-1)
    else:
        img = band_image(band)
    return img, depth


def band_of(name: str) -> int | str:
    """Render band of a synthetic rig camera name (``ms490`` -> 490, ``rgb_left`` -> rgb)."""
    if name.startswith("thermal"):
        return "thermal"
    if name.startswith("rgb"):
        return "rgb"
    return int(name[2:])


@dataclass
class SyntheticCapture:
    """A rendered capture with ground truth.

    Attributes
    ----------
    cameras : dict[str, PinholeCamera]
        Master ``ms800`` and slaves.
    images : dict[str, numpy.ndarray]
        Rendered images.
    depth : numpy.ndarray
        True master depth (m).
    points : numpy.ndarray
        Master hit points (H x W x 3, rig frame, m).
    material : numpy.ndarray
        Master material map (0 ground, 1 box top, 2 box side).
    scene : Scene
        The scene rendered.
    """

    cameras: dict[str, PinholeCamera]
    images: dict[str, np.ndarray]
    depth: np.ndarray
    points: np.ndarray
    material: np.ndarray
    scene: Scene

    @property
    def slaves(self) -> dict[str, np.ndarray]:
        """Slave images (all but the master)."""
        return {k: v for k, v in self.images.items() if k != "ms800"}

    def control_points(
        self, slave: str, n: int = 200, seed: int = 0, margin_px: int = 6, material: int | None = 1
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Master pixels with their true slave pixel (visible in the slave).

        Parameters
        ----------
        slave
            Slave name.
        n
            Number of points.
        seed
            Random seed.
        margin_px
            Distance to the nearest material edge (px, master).
        material
            Restrict to one material (1 = box tops, the "canopy"); None = any.

        Returns
        -------
        master_px, slave_px : numpy.ndarray
            N x 2 pixel positions (x, y).
        depth_slave : numpy.ndarray
            N depths of the points in the slave frame (m).
        """
        rng = np.random.default_rng(seed)
        mat = self.material
        sel = np.ones(mat.shape, bool) if material is None else (mat == material)
        sel = cv2.erode(sel.astype(np.uint8), np.ones((2 * margin_px + 1,) * 2, np.uint8)) > 0
        cam = self.cameras[slave]
        ys, xs = np.nonzero(sel)
        order = rng.permutation(len(xs))
        pts = self.points[ys[order], xs[order]]
        q = cam.project(pts)
        zs = cam.to_camera(pts)[:, 2]
        inside = (
            (q[:, 0] >= 1) & (q[:, 1] >= 1) & (q[:, 0] < cam.width - 2) & (q[:, 1] < cam.height - 2)
        )
        # visibility: the slave's own ray through q must hit this same point
        keep = np.nonzero(inside)[0][: 4 * n]
        hit, _ = trace_pixels(self.scene, cam, q[keep])
        vis = np.linalg.norm(hit - pts[keep], axis=1) < 0.005
        keep = keep[vis][:n]
        return np.column_stack([xs[order][keep], ys[order][keep]]).astype(float), q[keep], zs[keep]


def _trace_dirs(scene: Scene, c: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = len(d)
    best = np.full(n, np.inf)
    mat = np.zeros(n, np.int8)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (scene.ground_depth - c[2]) / d[:, 2]
        best[t > 0] = t[t > 0]
        for box in scene.boxes:
            t = (box.top - c[2]) / d[:, 2]
            x = c[0] + t * d[:, 0]
            y = c[1] + t * d[:, 1]
            hit = (
                (t > 0) & (t < best) & (x >= box.x0) & (x <= box.x1) & (y >= box.y0) & (y <= box.y1)
            )
            best[hit] = t[hit]
            mat[hit] = 1
            for axis, lo, hi, olo, ohi in (
                (0, box.x0, box.x1, box.y0, box.y1),
                (1, box.y0, box.y1, box.x0, box.x1),
            ):
                for plane in (lo, hi):
                    t = (plane - c[axis]) / d[:, axis]
                    o = c[1 - axis] + t * d[:, 1 - axis]
                    z = c[2] + t * d[:, 2]
                    hit = (
                        (t > 0)
                        & (t < best)
                        & (o >= olo)
                        & (o <= ohi)
                        & (z >= box.top)
                        & (z <= scene.ground_depth)
                    )
                    best[hit] = t[hit]
                    mat[hit] = 2
    return c + best[:, None] * d, mat


def synthetic_capture(
    scale: float = 0.5,
    seed: int = 0,
    slaves: list[str] | None = None,
    scene: Scene | None = None,
) -> SyntheticCapture:
    """Render master + slaves of the synthetic rig over a random scene (fixed seed)."""
    scene = scene or make_scene(seed)
    cams = make_rig(scale, names=slaves)
    rng = np.random.default_rng(seed + 1)
    master = cams["ms800"]
    traced = trace(scene, master)
    images = {}
    for name, cam in cams.items():
        images[name], d = render(
            scene, cam, band_of(name), rng, traced=traced if name == "ms800" else None
        )
        if name == "ms800":
            depth = d
    return SyntheticCapture(cams, images, depth, traced[0], traced[1], scene)
