"""The rendered camera: what the robot's camera sees of the landmark, for a pose, a scene and disturbances.

Everything is drawn on an ideal pinhole canvas (:attr:`CameraModel.canvas`) and then resampled through the
lens model, so occlusion and perspective are exact and the distortion is OpenCV's own:

- the background at infinity (sky, tree line, clutter shapes with colours near the beacons') by a cv2.remap
  whose map is computed on an 8-px grid and interpolated (the map is smooth);
- the ground plane z = 0 by one homography (cv2.warpPerspective of a top-view texture), cut at the horizon;
- vertical cylinders (the beacons and any extra objects) as shaded vertical strips and a top cap, drawn far to
  near by the power of the camera with respect to each circle (d² − r², a correct visibility order for
  disjoint circles), into the image and into a label buffer (beacon i → i, anything else → 0);
- then lens distortion, Gaussian blur, a global and a smooth spatial brightness factor (shade ↔ sun), and
  Gaussian sensor noise.

What it does not model: shadows cast on the ground, specular highlights, motion blur, rolling shutter,
vignetting, colour cross-talk of a Bayer sensor, auto-exposure (use ``light_gain``), and temporal
independence of the noise: per frame the noise is a randomly offset window of a fixed Gaussian field made
from the scene seed (fresh ``cv2.randn`` noise would cost ~3 ms a frame). Rendering is deterministic for
(scene, pose, disturbance, seed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from control.camera_map import LINEAR_LANDMARK, Landmark, camera_map
from control.checks import check_numbers
from sim_backend.camera_model import NEAR_PLANE_M, CameraModel, rot_x, rot_y, rot_z

FloatArray = NDArray[np.float64]
BGR = tuple[int, int, int]

# Default beacon colours (BGR): saturated red, green, blue with headroom so that direct sun (×1.5) does not clip.
BEACON_RED: BGR = (30, 30, 165)
BEACON_GREEN: BGR = (35, 150, 30)
BEACON_BLUE: BGR = (165, 70, 25)

_PANO_W, _PANO_H = 2048, 384
_PANO_EL_TOP, _PANO_EL_BOTTOM = 0.75, -0.25  # elevation range of the panorama texture (rad)
_PANO_MARGIN = 400  # columns of wrap-around margin on each side of the panorama texture
_GROUND_RES_M = 0.02  # ground texture: metres per texel
_GROUND_HALF_M = 12.0  # ground texture covers ±12 m around the landmark (reflected beyond)
_MAP_STEP_PX = 8


@dataclass(frozen=True)
class Cylinder:
    """A vertical cylinder standing on the ground at world (x, y) (m), with a BGR albedo colour."""

    x_m: float
    y_m: float
    radius_m: float = 0.06
    height_m: float = 0.5
    bgr: BGR = (128, 128, 128)

    def __post_init__(self) -> None:
        check_numbers(self, finite=("x_m", "y_m"), positive=("radius_m", "height_m"))
        if len(self.bgr) != 3 or not all(0 <= int(c) <= 255 for c in self.bgr):
            raise ValueError(f"Cylinder.bgr must be three integers in 0..255, got {self.bgr!r}")


@dataclass(frozen=True)
class BeaconStyle:
    """Size and colour of one beacon cylinder. The default height (0.5 m = 2 × the default mount height) puts
    the beacon's mid-height at the camera's height, so a level camera sees the three centroids on one
    horizontal line (the assumption of the roll correction, eqs. 57–59)."""

    radius_m: float = 0.06
    height_m: float = 0.5
    bgr: BGR = BEACON_RED


DEFAULT_BEACONS: tuple[BeaconStyle, BeaconStyle, BeaconStyle] = (
    BeaconStyle(bgr=BEACON_RED), BeaconStyle(bgr=BEACON_GREEN), BeaconStyle(bgr=BEACON_BLUE),
)


@dataclass(frozen=True)
class Scene:
    """Landmark, beacon styles, extra objects and the textures' seed.

    ``objects`` are extra cylinders (distractors, occluders, or exact beacon-coloured decoys for failure
    tests). ``clutter`` adds background shapes and ground patches in colours near — never equal to — the
    beacons'; ``exact_color_clutter`` adds background shapes of exactly the beacons' colours.
    """

    landmark: Landmark = LINEAR_LANDMARK
    beacons: tuple[BeaconStyle, BeaconStyle, BeaconStyle] = DEFAULT_BEACONS
    objects: tuple[Cylinder, ...] = ()
    clutter: bool = True
    exact_color_clutter: bool = False
    sun_azimuth_rad: float = 0.8  # world azimuth the sunlight comes from
    sun_elevation_rad: float = 0.7
    ambient: float = 0.55  # shading of a cylinder's side facing away from the sun (fraction of albedo)
    seed: int = 0

    def __post_init__(self) -> None:
        if len(self.beacons) != 3:
            raise ValueError(f"Scene.beacons must have 3 styles, got {len(self.beacons)}")

    def beacon_cylinders(self) -> list[Cylinder]:
        b = self.landmark.beacons
        return [Cylinder(float(b[i, 0]), float(b[i, 1]), s.radius_m, s.height_m, s.bgr)
                for i, s in enumerate(self.beacons)]


@dataclass(frozen=True)
class Disturbance:
    """Per-frame conditions: camera roll/pitch (added to the mount's), light and image degradations."""

    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    light_gain: float = 1.0  # global brightness: ≈ 0.5 deep shade … 1.0 overcast … 1.4 direct sun
    light_field: float = 0.0  # amplitude of a smooth spatial brightness variation (0: uniform, 0.3: ±30 %)
    noise_sigma: float = 2.0  # standard deviation of the sensor noise (grey levels)
    blur_sigma_px: float = 0.6  # the optical blur (Gaussian σ)

    def __post_init__(self) -> None:
        check_numbers(self, finite=("roll_rad", "pitch_rad"),
                      nonnegative=("light_gain", "light_field", "noise_sigma", "blur_sigma_px"))


@dataclass(frozen=True, eq=False)
class RenderedFrame:
    """A rendered camera image and the ground truth used to make it.

    ``image`` BGR uint8 (H, W, 3); ``labels`` uint8 (H, W): 1, 2, 3 where beacon i is visible, else 0 (before
    blur and noise); ``zeta_true`` the beacons' bearings c(q) (rad, docs/paper-corrections.md); ``centroids_px`` (3, 2)
    centroid of each beacon's visible pixels in the distorted image (NaN if not visible); ``areas_px`` (3,);
    ``axis_px`` (3, 2) the projection of each beacon's mid-height axis point (NaN if behind the camera).
    """

    image: np.ndarray
    labels: np.ndarray
    q: FloatArray
    zeta_true: FloatArray
    centroids_px: FloatArray
    areas_px: FloatArray
    axis_px: FloatArray
    disturbance: Disturbance


def _near_color(bgr: BGR, rng: np.random.Generator) -> BGR:
    """A colour near ``bgr`` but outside its class: hue turned by 22–40°, or saturation halved."""
    hsv = cv2.cvtColor(np.array([[bgr]], dtype=np.uint8), cv2.COLOR_BGR2HSV_FULL)[0, 0].astype(int)  # hue 0..255
    if rng.random() < 0.7:
        turn = int(rng.uniform(16, 28)) * (1 if rng.random() < 0.5 else -1)  # 256 units per turn → 22–40°
        hsv[0] = (hsv[0] + turn) % 256
    else:
        hsv[1] = int(hsv[1] * rng.uniform(0.35, 0.55))
    hsv[2] = int(np.clip(hsv[2] * rng.uniform(0.8, 1.2), 40, 230))
    out = cv2.cvtColor(np.array([[hsv]], dtype=np.uint8), cv2.COLOR_HSV2BGR_FULL)[0, 0]
    return int(out[0]), int(out[1]), int(out[2])


def _chroma(bgr: BGR) -> NDArray[np.float64]:
    """Brightness-invariant chroma ((U − 128)/Y, (V − 128)/Y) of a colour (as vision.color_lut projects)."""
    y, u, v = cv2.cvtColor(np.array([[bgr]], dtype=np.uint8), cv2.COLOR_BGR2YUV)[0, 0].astype(float)
    return np.array([(u - 128) / (y + 1), (v - 128) / (y + 1)])


def _random_colours(rng: np.random.Generator, n: int, avoid: list[BGR], min_dist: float = 0.4) -> list[BGR]:
    """``n`` random clutter colours whose chroma is at least ``min_dist`` from every colour in ``avoid``."""
    out: list[BGR] = []
    ref = [_chroma(a) for a in avoid]
    while len(out) < n:
        c = rng.integers(30, 220, 3)
        col: BGR = (int(c[0]), int(c[1]), int(c[2]))
        if all(np.hypot(*(_chroma(col) - r)) >= min_dist for r in ref):
            out.append(col)
    return out


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, int], cells: tuple[int, int]) -> np.ndarray:
    """Smooth random field in [−1, 1] of ``shape`` (h, w), from a (cells) grid upsampled bicubically."""
    small = rng.uniform(-1, 1, size=cells).astype(np.float32)
    return np.clip(cv2.resize(small, (shape[1], shape[0]), interpolation=cv2.INTER_CUBIC), -1, 1)


def make_ground_texture(scene: Scene) -> np.ndarray:
    """Top view of the ground around the landmark: mottled dirt and grass with near-colour patches (BGR)."""
    rng = np.random.default_rng([scene.seed, 1])
    n = round(2 * _GROUND_HALF_M / _GROUND_RES_M)
    shape = (n, n)
    mix = 0.5 + 0.35 * _smooth_noise(rng, shape, (12, 12)) + 0.15 * _smooth_noise(rng, shape, (60, 60))
    grain = 0.08 * _smooth_noise(rng, shape, (300, 300))
    dirt = np.array([70, 95, 120], np.float32)
    grass = np.array([55, 105, 80], np.float32)
    tex = (dirt * (1 - mix[..., None]) + grass * mix[..., None]) * (1 + grain[..., None])
    tex = np.clip(tex, 0, 255).astype(np.uint8)
    if scene.clutter:
        colours = [_near_color(b.bgr, rng) for b in scene.beacons for _ in range(6)]
        for colour in colours:
            # patches (leaves, litter) beyond 1.5 m of the beacons' line, so they do not touch the beacons
            while True:
                x, y = rng.uniform(-_GROUND_HALF_M * 0.7, _GROUND_HALF_M * 0.7, 2)
                if abs(y) > 1.5 or abs(x) > 3.0:
                    break
            c = (int((x + _GROUND_HALF_M) / _GROUND_RES_M), int((_GROUND_HALF_M - y) / _GROUND_RES_M))
            axes = (int(rng.uniform(3, 12)), int(rng.uniform(3, 12)))
            cv2.ellipse(tex, c, axes, float(rng.uniform(0, 180)), 0, 360, colour, -1, cv2.LINE_AA)
    return tex


def make_panorama(scene: Scene) -> np.ndarray:
    """Background at infinity, columns = world azimuth 0..2π, rows = elevation top..bottom (BGR, wrapped)."""
    rng = np.random.default_rng([scene.seed, 2])
    h, w = _PANO_H, _PANO_W
    el = np.linspace(_PANO_EL_TOP, _PANO_EL_BOTTOM, h, dtype=np.float32)
    sky_top = np.array([210, 170, 130], np.float32)
    sky_low = np.array([235, 225, 215], np.float32)
    t = np.clip(el / _PANO_EL_TOP, 0, 1)[:, None, None]
    pano = np.broadcast_to(sky_low * (1 - t) + sky_top * t, (h, 1, 3)).repeat(w, axis=1).copy()
    row0 = (_PANO_EL_TOP / (_PANO_EL_TOP - _PANO_EL_BOTTOM)) * h  # the horizon row
    # a tree line / buildings of varying height, dark greens and greys
    heights = 0.04 + 0.10 * (0.5 + 0.5 * _smooth_noise(rng, (1, w), (1, 40))[0])
    heights += 0.03 * _smooth_noise(rng, (1, w), (1, 400))[0]
    top_rows = (row0 - heights * h / (_PANO_EL_TOP - _PANO_EL_BOTTOM)).astype(int)
    rows = np.arange(h)[:, None]
    band = rows >= top_rows[None, :]
    shade = 0.75 + 0.25 * _smooth_noise(rng, (h, w), (24, 200))
    tree = np.array([45, 80, 55], np.float32)
    pano[band] = (tree * shade[..., None])[band]
    pano = np.clip(pano, 0, 255).astype(np.uint8)
    if scene.clutter:
        colours: list[BGR] = [_near_color(b.bgr, rng) for b in scene.beacons for _ in range(8)]
        colours += _random_colours(rng, 20, [b.bgr for b in scene.beacons])
        if scene.exact_color_clutter:
            colours += [b.bgr for b in scene.beacons]
        for colour in colours:
            cx = int(rng.uniform(0, w))
            cy = int(row0 - rng.uniform(0.0, 0.12) * h / (_PANO_EL_TOP - _PANO_EL_BOTTOM))
            a, b = int(rng.uniform(4, 22)), int(rng.uniform(4, 30))
            if rng.random() < 0.5:
                cv2.rectangle(pano, (cx - a, cy - b), (cx + a, cy + b), colour, -1)
            else:
                cv2.ellipse(pano, (cx, cy), (a, b), 0, 0, 360, colour, -1, cv2.LINE_AA)
    return np.concatenate([pano[:, -_PANO_MARGIN:], pano, pano[:, :_PANO_MARGIN]], axis=1)


def _clip_near(poly_c: FloatArray) -> FloatArray:
    """Clip a convex polygon (N, 3) in camera coordinates to z ≥ NEAR_PLANE_M (Sutherland–Hodgman)."""
    z = poly_c[:, 2]
    inside = z >= NEAR_PLANE_M
    if inside.all():
        return poly_c
    if not inside.any():
        return poly_c[:0]
    out = []
    n = len(poly_c)
    for i in range(n):
        a, b = poly_c[i], poly_c[(i + 1) % n]
        ia, ib = a[2] >= NEAR_PLANE_M, b[2] >= NEAR_PLANE_M
        if ia:
            out.append(a)
        if ia != ib:
            t = (NEAR_PLANE_M - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out)


class Renderer:
    """Renders camera frames of a :class:`Scene` through a :class:`CameraModel`.

    Textures are made once per renderer (from ``scene.seed``); :meth:`render` takes a few milliseconds.
    """

    def __init__(self, camera: CameraModel | None = None, scene: Scene | None = None) -> None:
        self.camera = camera or CameraModel()
        self.scene = scene or Scene()
        self._ground = make_ground_texture(self.scene)
        self._pano = make_panorama(self.scene)
        self._ground_far = tuple(float(v) for v in self._ground.reshape(-1, 3).mean(axis=0))
        w, h, _, _ = self.camera.canvas
        self._canvas_size = (w, h)
        self._kc = self.camera.canvas_matrix
        self._kc_inv = np.linalg.inv(self._kc)
        # coarse map nodes at pixels (k + ½)·step − ½, which is where cv2.resize puts them when upsampling
        gu = (np.arange(-(-w // _MAP_STEP_PX)) + 0.5) * _MAP_STEP_PX - 0.5
        gv = (np.arange(-(-h // _MAP_STEP_PX)) + 0.5) * _MAP_STEP_PX - 0.5
        uu, vv = np.meshgrid(gu, gv)
        self._grid_rays = np.stack([uu, vv, np.ones_like(uu)], axis=-1) @ self._kc_inv.T  # (gh, gw, 3)
        self._grid_shape = uu.shape
        self._noise_banks: dict[float, np.ndarray] = {}
        cw, ch = self.camera.size
        # work buffers reused from frame to frame (fresh large arrays cost page faults, ~0.5 ms per MB)
        self._buf = {
            "canvas": np.zeros((h, w, 3), np.uint8), "labels": np.zeros((h, w), np.uint8),
            "ground": np.zeros((h, w, 3), np.uint8), "mask": np.zeros((h, w), np.uint8),
            "distorted": np.zeros((ch, cw, 3), np.uint8), "blurred": np.zeros((ch, cw, 3), np.uint8),
            "gain1": np.zeros((ch, cw), np.uint8), "gain3": np.zeros((ch, cw, 3), np.uint8),
            "lit": np.zeros((ch, cw, 3), np.uint8), "noisy": np.zeros((ch, cw, 3), np.uint8),
        }
        self._cylinders = self.scene.beacon_cylinders() + list(self.scene.objects)
        self._labels = [1, 2, 3] + [0] * len(self.scene.objects)
        s = self.scene
        self._sun = np.array([math.cos(s.sun_azimuth_rad), math.sin(s.sun_azimuth_rad)]) * math.cos(
            s.sun_elevation_rad)
        self._sun_up = math.sin(s.sun_elevation_rad)

    # ------------------------------------------------------------------------------------------------------

    def render(self, q: ArrayLike, disturbance: Disturbance | None = None, seed: int = 0) -> RenderedFrame:
        """Render the camera image at world pose q = (x, y, θ) (m, m, rad); deterministic for ``seed``."""
        qq = np.asarray(q, dtype=float).reshape(3)
        if not np.isfinite(qq).all():
            raise ValueError(f"render: pose q must be finite, got {qq.tolist()}")
        dist = disturbance or Disturbance()
        rng = np.random.default_rng([seed, 7])
        cam = self.camera
        r_wc = cam.rotation_world_from_camera(float(qq[2]), dist.roll_rad, dist.pitch_rad)
        c_w = cam.camera_position_world(qq)
        ground_poly, sky_poly = self._ground_region(r_wc)
        sky_rows = (0, 0)
        if len(sky_poly) >= 3:
            sky_rows = (math.floor(sky_poly[:, 1].min()), math.ceil(sky_poly[:, 1].max()) + 1)
        canvas = self._buf["canvas"]
        self._background(canvas, r_wc, float(qq[2]), sky_rows)
        self._ground_into(canvas, r_wc, c_w, ground_poly)
        labels_c = self._buf["labels"]
        labels_c.fill(0)
        boxes = self._objects_into(canvas, labels_c, r_wc, c_w)
        image: np.ndarray
        if cam.distortion_maps is None:
            image = canvas
            labels = labels_c.copy()
        else:
            image = cam.apply_distortion(canvas, dst=self._buf["distorted"])
            labels = cam.apply_distortion(labels_c, nearest=True)
        if dist.blur_sigma_px > 0:
            image = cv2.GaussianBlur(image, (0, 0), dist.blur_sigma_px, dst=self._buf["blurred"])
        image = self._lighting(image, dist, rng)
        if dist.noise_sigma > 0:
            image = self._add_noise(image, dist.noise_sigma, rng)
        else:
            image = image.copy()
        centroids = np.full((3, 2), np.nan)
        areas = np.zeros(3)
        for i in range(3):
            roi = self._distorted_box(boxes.get(i + 1))
            if roi is None:
                continue
            x0, y0, x1, y1 = roi
            # cv2's stub types src2 as an array only; compare() takes a scalar at run time
            m = cv2.moments(cv2.compare(labels[y0:y1, x0:x1], i + 1, cv2.CMP_EQ), binaryImage=True)  # type: ignore[call-overload]
            if m["m00"] > 0:
                areas[i] = m["m00"]
                centroids[i] = (m["m10"] / m["m00"] + x0, m["m01"] / m["m00"] + y0)
        b = self.scene.landmark.beacons
        mids = np.array([[b[i, 0], b[i, 1], self.scene.beacons[i].height_m / 2] for i in range(3)])
        axis_px, _ = cam.project_world(mids, qq, dist.roll_rad, dist.pitch_rad)
        return RenderedFrame(image, labels, qq, camera_map(qq, self.scene.landmark), centroids, areas,
                             axis_px, dist)

    def _distorted_box(self, box: list[float] | None) -> tuple[int, int, int, int] | None:
        """Canvas bounding box (u0, v0, u1, v1) → a covering box in the distorted image, clipped to it."""
        if box is None:
            return None
        cam = self.camera
        u0, v0, u1, v1 = box
        if cam.distortion_maps is None:  # the canvas is the image: the box as is, with the same margin
            x0, y0 = int(max(0, math.floor(u0) - 3)), int(max(0, math.floor(v0) - 3))
            x1, y1 = int(min(cam.width_px, math.ceil(u1) + 4)), int(min(cam.height_px, math.ceil(v1) + 4))
            return (x0, y0, x1, y1) if x1 > x0 and y1 > y0 else None
        us = np.linspace(u0, u1, 5)
        vs = np.linspace(v0, v1, 5)
        edge = np.concatenate([np.stack([us, np.full(5, v0)], 1), np.stack([us, np.full(5, v1)], 1),
                               np.stack([np.full(5, u0), vs], 1), np.stack([np.full(5, u1), vs], 1)])
        ideal = (edge - self._kc[:2, 2]) / [self._kc[0, 0], self._kc[1, 1]]
        px = cam.project_camera_points(np.column_stack([ideal, np.ones(len(ideal))]))
        x0 = int(max(0, math.floor(px[:, 0].min()) - 3))
        y0 = int(max(0, math.floor(px[:, 1].min()) - 3))
        x1 = int(min(cam.width_px, math.ceil(px[:, 0].max()) + 4))
        y1 = int(min(cam.height_px, math.ceil(px[:, 1].max()) + 4))
        if x1 <= x0 or y1 <= y0:
            return None
        return x0, y0, x1, y1

    # ------------------------------------------------------------------------------------------------------
    # layers

    def _background(self, out: np.ndarray, r_wc: FloatArray, theta: float, rows: tuple[int, int]) -> None:
        """The panorama at infinity into canvas rows [r0, r1), via a map computed on a coarse grid."""
        w, h = self._canvas_size
        g0 = max(0, rows[0] // _MAP_STEP_PX)
        g1 = min(self._grid_shape[0], -(-rows[1] // _MAP_STEP_PX))
        if g1 <= g0:
            return
        d = self._grid_rays[g0:g1] @ r_wc.T  # world directions of the grid rays
        yaw_axis = theta + math.pi / 2  # world azimuth of the optical axis for a level camera
        az = np.arctan2(d[..., 1], d[..., 0])
        rel = np.mod(az - yaw_axis + math.pi, 2 * math.pi) - math.pi
        el = np.clip(np.arctan2(d[..., 2], np.hypot(d[..., 0], d[..., 1])), _PANO_EL_BOTTOM, _PANO_EL_TOP)
        col0 = (yaw_axis % (2 * math.pi)) * _PANO_W / (2 * math.pi) + _PANO_MARGIN
        maps = np.empty((*d.shape[:2], 2), np.float32)
        maps[..., 0] = col0 + rel * _PANO_W / (2 * math.pi)
        maps[..., 1] = (_PANO_EL_TOP - el) / (_PANO_EL_TOP - _PANO_EL_BOTTOM) * (_PANO_H - 1)
        gh, gw = maps.shape[:2]
        fine = cv2.resize(maps, (gw * _MAP_STEP_PX, gh * _MAP_STEP_PX), interpolation=cv2.INTER_LINEAR)
        r0 = g0 * _MAP_STEP_PX
        r1 = min(h, g1 * _MAP_STEP_PX)
        cv2.remap(self._pano, fine[: r1 - r0, :w], None, cv2.INTER_LINEAR, dst=out[r0:r1],
                  borderMode=cv2.BORDER_REPLICATE)

    def _ground_region(self, r_wc: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Canvas polygons below and above the horizon (world z of the pixel ray, linear in the pixel)."""
        w, h = self._canvas_size
        a, b, c = r_wc[2] @ self._kc_inv
        corners = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]])
        val = a * corners[:, 0] + b * corners[:, 1] + c
        return _clip_halfplane(corners, val), _clip_halfplane(corners, -val)

    def _ground_into(self, canvas: np.ndarray, r_wc: FloatArray, c_w: FloatArray, poly: FloatArray) -> None:
        """Warp the ground texture onto the canvas inside ``poly`` (the part below the horizon)."""
        if len(poly) < 3:
            return
        w, h = self._canvas_size
        r0 = int(max(0, math.floor(poly[:, 1].min())))
        r1 = int(min(h, math.ceil(poly[:, 1].max()) + 1))
        if r1 <= r0:
            return
        r_cw = r_wc.T
        s = _GROUND_RES_M
        m_tex = np.array([[s, 0.0, -_GROUND_HALF_M], [0.0, -s, _GROUND_HALF_M], [0.0, 0.0, 1.0]])
        plane = np.column_stack([r_cw[:, 0], r_cw[:, 1], -r_cw @ c_w])  # (X, Y, 1) on z = 0 → camera
        shift = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, -r0], [0.0, 0.0, 1.0]])
        hom = shift @ self._kc @ plane @ m_tex
        # nearest texel: 4× cheaper than bilinear here, and the texture is smooth at the texel scale
        ground = cv2.warpPerspective(self._ground, hom, (w, r1 - r0), dst=self._buf["ground"][: r1 - r0],
                                     flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                                     borderValue=self._ground_far)
        mask = self._buf["mask"][: r1 - r0]
        mask.fill(0)
        pts = np.round((poly - [0.0, r0]) * 16).astype(np.int32)
        cv2.fillConvexPoly(mask, pts, 255, cv2.LINE_8, 4)
        cv2.copyTo(ground, mask, canvas[r0:r1])

    def _objects_into(
        self, canvas: np.ndarray, labels: np.ndarray, r_wc: FloatArray, c_w: FloatArray
    ) -> dict[int, list[float]]:
        """Shaded cylinders, far to near (power distance), into the canvas and the label buffer.

        Returns the canvas bounding box (u0, v0, u1, v1) of everything drawn per non-zero label."""
        cx, cy = c_w[0], c_w[1]
        order = []
        for k, cyl in enumerate(self._cylinders):
            dx, dy = cyl.x_m - cx, cyl.y_m - cy
            power = dx * dx + dy * dy - cyl.radius_m ** 2
            if power > 1e-6:  # camera outside the cylinder
                order.append((power, k))
        order.sort(reverse=True)
        r_cw = r_wc.T
        kc = self._kc
        w, h = self._canvas_size
        boxes: dict[int, list[float]] = {}
        for _, k in order:
            cyl = self._cylinders[k]
            self._draw_cylinder(canvas, labels, cyl, self._labels[k], r_cw, c_w, kc, w, h, boxes)
        return boxes

    def _draw_cylinder(
        self, canvas: np.ndarray, labels: np.ndarray, cyl: Cylinder, label: int, r_cw: FloatArray,
        c_w: FloatArray, kc: FloatArray, w: int, h: int, boxes: dict[int, list[float]],
    ) -> None:
        dx, dy = c_w[0] - cyl.x_m, c_w[1] - cyl.y_m
        dist = math.hypot(dx, dy)
        # quick cull: axis points behind the camera and the cylinder far outside the view
        axis = np.array([[cyl.x_m, cyl.y_m, 0.0], [cyl.x_m, cyl.y_m, cyl.height_m]])
        axis_c = (axis - c_w) @ r_cw.T
        if (axis_c[:, 2] < -cyl.radius_m).all():
            return
        half = math.acos(min(1.0, cyl.radius_m / dist))
        phi0 = math.atan2(dy, dx)
        width_px = kc[0, 0] * 2 * cyl.radius_m / max(dist, 1e-3)
        n = int(np.clip(width_px / 3.0, 6, 24))
        ang = np.linspace(phi0 - half, phi0 + half, n + 1)
        ring = np.stack([cyl.x_m + cyl.radius_m * np.cos(ang), cyl.y_m + cyl.radius_m * np.sin(ang)], axis=-1)
        bottom = np.column_stack([ring, np.zeros(n + 1)])
        top = np.column_stack([ring, np.full(n + 1, cyl.height_m)])
        bot_c = (bottom - c_w) @ r_cw.T
        top_c = (top - c_w) @ r_cw.T
        if max(bot_c[:, 2].max(), top_c[:, 2].max()) < NEAR_PLANE_M:
            return
        mid = 0.5 * (ang[:-1] + ang[1:])
        lambert = np.clip(np.cos(mid) * self._sun[0] + np.sin(mid) * self._sun[1], 0.0, 1.0)
        amb = self.scene.ambient
        shade = amb + (1.0 - amb) * lambert
        albedo = np.array(cyl.bgr, np.float64)
        colours = np.clip(albedo[None, :] * shade[:, None], 0, 255)
        if min(bot_c[:, 2].min(), top_c[:, 2].min()) >= NEAR_PLANE_M:
            # fast path: everything in front of the camera, project all generator end points at once
            pc = np.concatenate([bot_c, top_c])
            uv = np.empty((2 * (n + 1), 2))
            uv[:, 0] = kc[0, 0] * pc[:, 0] / pc[:, 2] + kc[0, 2]
            uv[:, 1] = kc[1, 1] * pc[:, 1] / pc[:, 2] + kc[1, 2]
            if uv[:, 0].max() < -1 or uv[:, 0].min() > w or uv[:, 1].max() < -1 or uv[:, 1].min() > h:
                return
            pts = np.round(np.clip(uv, -1e5, 1e5) * 16).astype(np.int32)
            b_, t_ = pts[: n + 1], pts[n + 1:]
            for i in range(n):
                quad = np.array([b_[i], b_[i + 1], t_[i + 1], t_[i]])
                cv2.fillConvexPoly(canvas, quad, colours[i].tolist(), cv2.LINE_8, 4)
                cv2.fillConvexPoly(labels, quad, int(label), cv2.LINE_8, 4)
            if label:
                _grow_box(boxes, label, [max(-1.0, uv[:, 0].min()), max(-1.0, uv[:, 1].min()),
                                         min(w + 1.0, uv[:, 0].max()), min(h + 1.0, uv[:, 1].max())])
        else:
            for i in range(n):
                quad = np.array([bot_c[i], bot_c[i + 1], top_c[i + 1], top_c[i]])
                self._fill(canvas, labels, quad, colours[i], label, kc, w, h, boxes)
        if c_w[2] > cyl.height_m:  # the top cap is visible from above
            a = np.linspace(0, 2 * math.pi, 25)[:-1]
            cap = np.column_stack([cyl.x_m + cyl.radius_m * np.cos(a), cyl.y_m + cyl.radius_m * np.sin(a),
                                   np.full(24, cyl.height_m)])
            cap_shade = amb + (1.0 - amb) * self._sun_up
            self._fill(canvas, labels, (cap - c_w) @ r_cw.T, albedo * cap_shade, label, kc, w, h, boxes)

    @staticmethod
    def _fill(canvas: np.ndarray, labels: np.ndarray, poly_c: FloatArray, bgr: FloatArray, label: int,
              kc: FloatArray, w: int, h: int, boxes: dict[int, list[float]]) -> None:
        poly = _clip_near(poly_c)
        if len(poly) < 3:
            return
        u = kc[0, 0] * poly[:, 0] / poly[:, 2] + kc[0, 2]
        v = kc[1, 1] * poly[:, 1] / poly[:, 2] + kc[1, 2]
        if u.max() < -1 or u.min() > w or v.max() < -1 or v.min() > h:
            return
        # keep coordinates representable with 4 fractional bits in int32
        pts = np.round(np.clip(np.column_stack([u, v]), -1e5, 1e5) * 16).astype(np.int32)
        colour = tuple(float(c) for c in np.clip(bgr, 0, 255))
        cv2.fillConvexPoly(canvas, pts, colour, cv2.LINE_8, 4)
        cv2.fillConvexPoly(labels, pts, int(label), cv2.LINE_8, 4)
        if label:
            _grow_box(boxes, label, [max(-1.0, u.min()), max(-1.0, v.min()), min(w + 1.0, u.max()),
                                     min(h + 1.0, v.max())])

    # ------------------------------------------------------------------------------------------------------
    # photometry

    def _lighting(self, image: np.ndarray, dist: Disturbance, rng: np.random.Generator) -> np.ndarray:
        """Multiply by light_gain × (1 + light_field · smooth field), saturating at 255."""
        if dist.light_field == 0 and dist.light_gain == 1.0:
            return image
        h, w = image.shape[:2]
        g = dist.light_gain * 128.0  # gain in 1/128 units
        gain1 = self._buf["gain1"]
        if dist.light_field > 0:
            small = rng.uniform(-1, 1, size=(3, 4)).astype(np.float32)
            fld = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
            cv2.convertScaleAbs(fld, dst=gain1, alpha=g * dist.light_field, beta=g)
        else:
            gain1.fill(min(255, round(g)))
        gain3 = cv2.cvtColor(gain1, cv2.COLOR_GRAY2BGR, dst=self._buf["gain3"])
        return cv2.multiply(image, gain3, dst=self._buf["lit"], scale=1.0 / 128.0)

    def _add_noise(self, image: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
        """image + n, saturated to 0..255, n ~ round(N(0, sigma²)) from a bank shifted per frame.

        The bank is kept as its positive and negative parts in uint8 (each pixel has at most one non-zero),
        so that two saturating uint8 operations give exactly clip(image + n): 5× cheaper than adding int16."""
        h, w = image.shape[:2]
        key = round(float(sigma), 3)
        bank = self._noise_banks.get(key)
        if bank is None:
            nrng = np.random.default_rng([self.scene.seed, 3])
            n = np.round(nrng.standard_normal((h + 64, w + 64, 3), dtype=np.float32) * key)
            n = np.clip(n, -255, 255).astype(np.int16)
            bank = np.stack([np.maximum(n, 0), np.maximum(-n, 0)]).astype(np.uint8)
            self._noise_banks[key] = bank
        oy, ox = (int(v) for v in rng.integers(0, 64, 2))
        out = cv2.add(image, bank[0, oy:oy + h, ox:ox + w], dst=self._buf["noisy"])
        return cv2.subtract(out, bank[1, oy:oy + h, ox:ox + w], dst=out).copy()


def _grow_box(boxes: dict[int, list[float]], label: int, box: list[float]) -> None:
    old = boxes.get(label)
    if old is not None:
        box = [min(old[0], box[0]), min(old[1], box[1]), max(old[2], box[2]), max(old[3], box[3])]
    boxes[label] = box


def _clip_halfplane(poly: FloatArray, val: FloatArray) -> FloatArray:
    """Part of a convex polygon where the linear function (values ``val`` at the vertices) is < 0."""
    out = []
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        va, vb = val[i], val[(i + 1) % n]
        if va < 0:
            out.append(a)
        if (va < 0) != (vb < 0):
            t = va / (va - vb)
            out.append(a + t * (b - a))
    return np.array(out)


# ----------------------------------------------------------------------------------------------------------
# checkerboards for camera calibration


@dataclass(frozen=True)
class BoardView:
    """A checkerboard's pose in the camera frame: rotation vector (rad) and translation (m) of its origin."""

    rvec: tuple[float, float, float]
    tvec: tuple[float, float, float]


def board_views(n: int, board: tuple[int, int], square_m: float, seed: int = 0,
                camera: CameraModel | None = None) -> list[BoardView]:
    """``n`` varied views of a board (``board`` = inner corners (cols, rows)) that stay inside the image."""
    cam = camera or CameraModel()
    rng = np.random.default_rng([seed, 11])
    cols, rows = board
    bw, bh = (cols + 1) * square_m, (rows + 1) * square_m
    views: list[BoardView] = []
    tries = 0
    while len(views) < n and tries < 100 * n:
        tries += 1
        tilt = rng.uniform(-0.6, 0.6, 2)
        spin = rng.uniform(-0.3, 0.3)
        rmat = rot_x(tilt[0]) @ rot_y(tilt[1]) @ rot_z(spin)
        depth = rng.uniform(1.2, 2.2) * max(bw, bh) * cam.fx_px / cam.width_px
        centre = np.array([rng.uniform(-0.25, 0.25) * depth, rng.uniform(-0.2, 0.2) * depth, depth])
        # board origin at its first inner corner; centre the board on ``centre``
        t = centre - rmat @ np.array([(cols - 1) * square_m / 2, (rows - 1) * square_m / 2, 0.0])
        outline = np.array([[-square_m, -square_m, 0], [cols * square_m, -square_m, 0],
                            [cols * square_m, rows * square_m, 0], [-square_m, rows * square_m, 0]])
        pc = outline @ rmat.T + t
        if (pc[:, 2] <= 0.05).any():
            continue
        px = cam.project_camera_points(pc)
        margin = 8
        if (px[:, 0] < margin).any() or (px[:, 0] > cam.width_px - margin).any() or \
                (px[:, 1] < margin).any() or (px[:, 1] > cam.height_px - margin).any():
            continue
        rvec, _ = cv2.Rodrigues(rmat)
        views.append(BoardView(tuple(float(v) for v in rvec.ravel()), tuple(float(v) for v in t)))  # type: ignore[arg-type]
    if len(views) < n:
        raise ValueError(f"board_views: could only place {len(views)} of {n} boards inside the image")
    return views


def render_checkerboard(
    view: BoardView, board: tuple[int, int], square_m: float, camera: CameraModel | None = None, *,
    noise_sigma: float = 1.5, blur_sigma_px: float = 0.7, seed: int = 0,
) -> tuple[np.ndarray, FloatArray]:
    """Image (BGR uint8) of a checkerboard at ``view``, and the true pixel positions (N, 2) of its inner
    corners in OpenCV's order (row by row, ``board`` = inner corners (cols, rows))."""
    cam = camera or CameraModel()
    cols, rows = board
    ppsq = 48  # texture pixels per square
    nx, ny = cols + 3, rows + 3  # squares across including a white border of one square
    tex = np.full((ny * ppsq, nx * ppsq), 235, np.uint8)
    ii, jj = np.meshgrid(np.arange(rows + 1), np.arange(cols + 1), indexing="ij")
    for i, j in zip(ii.ravel(), jj.ravel(), strict=True):
        if (i + j) % 2 == 0:
            y0, x0 = (i + 1) * ppsq, (j + 1) * ppsq
            tex[y0:y0 + ppsq, x0:x0 + ppsq] = 25
    tex_bgr = cv2.cvtColor(tex, cv2.COLOR_GRAY2BGR)
    rmat, _ = cv2.Rodrigues(np.array(view.rvec, dtype=float))
    t = np.array(view.tvec, dtype=float)
    s = square_m / ppsq
    # texture pixel (a, b) → board point ((a − 2·ppsq)·s, (b − 2·ppsq)·s, 0); inner corner (0,0) at texel 2·ppsq
    m_tex = np.array([[s, 0.0, -2 * ppsq * s], [0.0, s, -2 * ppsq * s], [0.0, 0.0, 1.0]])
    plane = np.column_stack([rmat[:, 0], rmat[:, 1], t])
    # texel centres are at integer coordinates in warpPerspective; shift by half a texel
    m_tex = m_tex @ np.array([[1.0, 0, 0.5], [0, 1.0, 0.5], [0, 0, 1.0]])
    hom = cam.canvas_matrix @ plane @ m_tex
    w, h, _, _ = cam.canvas
    rng = np.random.default_rng([seed, 13])
    bg = np.full((h, w, 3), 120, np.uint8)
    bg = np.clip(bg + 40 * _smooth_noise(rng, (h, w), (4, 5))[..., None], 0, 255).astype(np.uint8)
    canvas = cv2.warpPerspective(tex_bgr, hom, (w, h), dst=bg, flags=cv2.INTER_AREA, borderMode=cv2.BORDER_TRANSPARENT)
    image = cam.apply_distortion(canvas)
    if blur_sigma_px > 0:
        image = cv2.GaussianBlur(image, (0, 0), blur_sigma_px)
    if noise_sigma > 0:
        noise = np.round(rng.standard_normal(image.shape) * noise_sigma).astype(np.int16)
        image = cv2.add(image, noise, dtype=cv2.CV_8U)
    obj = np.array([[j * square_m, i * square_m, 0.0] for i in range(rows) for j in range(cols)])
    corners = cam.project_camera_points(obj @ rmat.T + t)
    return image, corners


_NONE = np.array(None, dtype=object)  # np.where's fill for NaN: None in JSON (numpy's stub takes no bare None)


def render_info(frame: RenderedFrame) -> dict[str, Any]:
    """Ground truth of a frame as plain JSON-able values (for logs and tests)."""
    return {
        "q": frame.q.tolist(), "zeta_true": frame.zeta_true.tolist(),
        "centroids_px": np.where(np.isnan(frame.centroids_px), _NONE, frame.centroids_px).tolist(),
        "areas_px": frame.areas_px.tolist(),
    }


__all__ = [
    "BEACON_BLUE", "BEACON_GREEN", "BEACON_RED", "DEFAULT_BEACONS", "BeaconStyle", "BoardView", "Cylinder",
    "Disturbance", "RenderedFrame", "Renderer", "Scene", "board_views", "render_checkerboard",
    "render_info",
]


# ----------------------------------------------------------------------------------------------------------
# colour-calibration samples


DEFAULT_SAMPLE_POSES: tuple[tuple[float, float, float], ...] = ((0.3, -2.0, 0.1), (0.5, -1.0, 0.35), (-0.6, -3.0, -0.2))
DEFAULT_SAMPLE_GAINS: tuple[float, ...] = (1.0, 0.8, 1.2)


def color_samples(
    renderer: Renderer, poses: tuple[tuple[float, float, float], ...] = DEFAULT_SAMPLE_POSES,
    gains: tuple[float, ...] = DEFAULT_SAMPLE_GAINS, erode_px: int = 1,
) -> list[tuple[np.ndarray, np.ndarray, str]]:
    """(image, mask, class) samples for ``vision.color_lut.build_color_table``, as a user would select them:
    each beacon's visible pixels, eroded by ``erode_px`` so that no blended border pixel is included."""
    out = []
    kernel = np.ones((2 * erode_px + 1, 2 * erode_px + 1), np.uint8)
    for k, (q, g) in enumerate(zip(poses, gains, strict=True)):
        f = renderer.render(q, Disturbance(light_gain=g), seed=1000 + k)
        for i in range(3):
            mask = cv2.erode((f.labels == i + 1).astype(np.uint8) * 255, kernel)
            if mask.any():
                out.append((f.image, mask, f"b{i + 1}"))
    return out
