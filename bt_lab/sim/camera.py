"""The simulated camera: a rendered glass vial of coloured liquid on a cluttered bench.

Rendering is done in linear RGB, then encoded to sRGB, blurred a little (the lens), given
Gaussian sensor noise (in 8-bit levels) and quantised to a BGR ``uint8`` image, as a real camera
delivers. The scene:

- a wall and a bench, with a soft illumination gradient, and random clutter (boxes and discs
  of random colours) placed from ``clutter_seed``; the clutter stays put from frame to frame;
- the vial (``VialView``: where it stands and how big, in pixels): glass that lightens what is
  behind it, dark walls where the glass refracts, rounded bottom corners;
- the liquid, of a given CIELAB colour: transmitted light follows Beer-Lambert with the path
  length through a cylinder, so the middle is a little deeper in colour than the rims; the
  mean path is the nominal one, for which the liquid shows exactly the given colour;
- the liquid surface seen slightly from above (an ellipse, paler: it reflects the room), with a
  dark meniscus line at its front edge;
- a vertical specular highlight on the glass, over the liquid.

``render_vial_scene`` also returns the mask of the liquid's body pixels that show the liquid
itself (no highlight, surface or wall): the ground truth for testing ``vial_colour``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import cv2
import numpy as np

from bt_lab.clock import WallClock
from bt_lab.drivers.cameras.base import Camera, CameraError
from bt_lab.drivers.colour import lab_to_linear_rgb, linear_to_srgb

Lab = tuple[float, float, float]


@dataclass(frozen=True)
class VialView:
    """The vial in the image, in pixels: ``centre_x``, ``bottom_y`` (the glass's lowest row),
    outer ``width`` and ``height`` of the glass; ``fill_fraction`` of the height is liquid.
    ``highlight_at`` is the highlight's place across the vial (-1 left wall, +1 right wall);
    ``None`` draws none."""

    centre_x: float = 320.0
    bottom_y: float = 430.0
    width: float = 120.0
    height: float = 280.0
    fill_fraction: float = 0.6
    wall_px: float = 3.0
    highlight_at: float | None = -0.5

    def moved(self, **changes) -> VialView:
        return replace(self, **changes)

    @property
    def click_point(self) -> tuple[int, int]:
        """A point in the middle of the liquid, as a chemist would click it."""
        liquid_top = self.bottom_y - self.fill_fraction * self.height
        return int(round(self.centre_x + 0.1 * self.width)), int(round(0.5 * (liquid_top + self.bottom_y)))


def _background(size: tuple[int, int], clutter: int, rng: np.random.Generator) -> np.ndarray:
    w, h = size
    yy = np.linspace(0.0, 1.0, h)[:, None, None]
    xx = np.linspace(-1.0, 1.0, w)[None, :, None]
    wall = np.array([0.42, 0.42, 0.40]) * (1.05 - 0.15 * yy) * (1.0 - 0.08 * xx**2)
    image = np.broadcast_to(wall, (h, w, 3)).copy()
    bench_y = int(0.78 * h)
    image[bench_y:] = np.array([0.28, 0.22, 0.16]) * (1.0 - 0.1 * xx[0] ** 2)
    for _ in range(clutter):
        colour = rng.uniform(0.02, 0.9, size=3)
        cx, cy = rng.uniform(0, w), rng.uniform(0.2 * h, h)
        if rng.random() < 0.5:
            half_w, half_h = rng.uniform(10, 70), rng.uniform(10, 90)
            x0, x1 = int(max(0, cx - half_w)), int(min(w, cx + half_w))
            y0, y1 = int(max(0, cy - half_h)), int(min(h, cy + half_h))
            image[y0:y1, x0:x1] = colour
        else:
            cv2.circle(image, (int(cx), int(cy)), int(rng.uniform(8, 50)), tuple(float(c) for c in colour), -1)
    return image


def render_vial_scene(
    liquid_lab: Lab,
    view: VialView = VialView(),
    size: tuple[int, int] = (640, 480),
    noise_sd: float = 3.0,
    rng: np.random.Generator | None = None,
    background: np.ndarray | None = None,
    clutter: int = 10,
) -> tuple[np.ndarray, np.ndarray]:
    """Render one frame: ``(image_bgr uint8, liquid_mask bool)``; ``size`` is ``(width, height)``.

    ``background`` (linear RGB, ``H x W x 3``) is reused when given; else one with ``clutter``
    objects is drawn from ``rng``. ``noise_sd`` is the sensor noise in 8-bit levels.
    """
    rng = rng if rng is not None else np.random.default_rng()
    w, h = size
    image = (background if background is not None else _background(size, clutter, rng)).copy()
    if image.shape != (h, w, 3):
        raise ValueError(f"background has shape {image.shape}, expected {(h, w, 3)}")

    half = view.width / 2.0
    top = view.bottom_y - view.height
    ys, xs = np.mgrid[0:h, 0:w].astype(float)
    u = (xs - view.centre_x) / half  # -1 .. 1 across the outer glass
    corner = 0.18 * view.width
    # Rounded bottom: distance below the corner circles' centres.
    dx = np.maximum(np.abs(xs - view.centre_x) - (half - corner), 0.0)
    dy = np.maximum(ys - (view.bottom_y - corner), 0.0)
    radial = np.hypot(dx, dy)
    glass = (np.abs(u) <= 1.0) & (ys >= top) & (ys <= view.bottom_y) & (radial <= corner)
    inner_half = half - view.wall_px
    u_in = (xs - view.centre_x) / inner_half
    interior = glass & (np.abs(u_in) < 1.0) & (radial <= corner - view.wall_px) & (ys >= top + view.wall_px)
    wall = glass & ~interior

    image[interior] = image[interior] * 0.85 + 0.08  # clear glass: a little haze
    image[wall] = np.array([0.12, 0.12, 0.13])

    surface_y = view.bottom_y - view.fill_fraction * view.height
    ellipse = 0.07 * view.width * np.sqrt(np.clip(1.0 - u_in**2, 0.0, 1.0))
    body = interior & (ys >= surface_y + ellipse)
    surface = interior & (ys >= surface_y - ellipse) & ~body

    transmittance = np.clip(lab_to_linear_rgb(np.asarray(liquid_lab, dtype=float)), 1e-4, 1.0)
    path = 0.5 + 0.5 * np.sqrt(np.clip(1.0 - u_in**2, 0.0, 1.0)) / (np.pi / 4.0)
    light = 1.0 - 0.04 * (ys - surface_y) / max(view.height, 1.0)  # a little darker lower down
    liquid = transmittance[None, None, :] ** path[..., None] * light[..., None]
    image[body] = liquid[body]
    image[surface] = 0.75 * liquid[surface] + 0.22
    meniscus = body & (ys < surface_y + ellipse + 1.5)
    image[meniscus] *= 0.55

    highlight_mask = np.zeros((h, w), bool)
    if view.highlight_at is not None:
        sigma = 0.035 * view.width
        profile = 0.75 * np.exp(-0.5 * ((xs - (view.centre_x + view.highlight_at * inner_half)) / sigma) ** 2)
        streak = interior & (ys > top + 0.08 * view.height) & (ys < view.bottom_y - 0.06 * view.height)
        image[streak] += profile[streak][:, None]
        highlight_mask = streak & (profile > 0.01)

    truth = body & ~meniscus & ~highlight_mask
    truth = cv2.erode(truth.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0

    srgb = linear_to_srgb(np.clip(image, 0.0, 1.0)) * 255.0
    srgb = cv2.GaussianBlur(srgb.astype(np.float32), (0, 0), 0.7)
    if noise_sd > 0:
        srgb = srgb + rng.normal(0.0, noise_sd, srgb.shape)
    bgr = np.clip(np.round(srgb[..., ::-1]), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(bgr), truth


LiquidColour = Lab | Callable[[float], Lab] | object


class SimulatedCamera(Camera):
    """A camera that renders the vial in front of it, coloured as the chemistry says now.

    ``liquid_colour`` is a fixed ``(L, a, b)``, a callable of the clock time (s) returning one,
    or an object with ``colour_lab()`` (a ``GoldReduction``). The run layer switches it with
    ``show(...)`` when the arm brings another vial before the camera. Sensor noise comes from
    ``seed``; the bench clutter from ``clutter_seed`` and stays the same from frame to frame.
    """

    width: int  # a rendered frame always has its size
    height: int

    def __init__(
        self,
        liquid_colour: LiquidColour = (92.0, -5.0, 32.0),
        clock=None,
        view: VialView = VialView(),
        width: int = 640,
        height: int = 480,
        noise_sd: float = 3.0,
        seed: int | None = None,
        clutter: int = 10,
        clutter_seed: int | None = 0,
    ):
        self._clock = clock if clock is not None else WallClock()
        self.width, self.height = int(width), int(height)
        self.view = view
        self.noise_sd = noise_sd
        self._rng = np.random.default_rng(seed)
        self._background = _background((self.width, self.height), clutter, np.random.default_rng(clutter_seed))
        self._liquid = liquid_colour
        self.last_liquid_mask: np.ndarray | None = None
        self._closed = False

    @property
    def settings(self) -> dict:
        """As a real camera's: a rendered image has no warm-up and a fixed exposure and white balance."""
        return {"driver": "sim", "width": self.width, "height": self.height, "warmup_frames": 0,
                "brightness_drift": self.brightness_drift, "noise_sd": self.noise_sd,
                "exposure": {"mode": "fixed (simulated)", "value": None},
                "white_balance": {"mode": "fixed (simulated, D65)", "value": None}}

    def show(self, liquid_colour: LiquidColour, view: VialView | None = None) -> None:
        """Put another vial (colour source, and optionally its place) before the camera."""
        self._liquid = liquid_colour
        if view is not None:
            self.view = view

    def liquid_lab_now(self) -> Lab:
        source = self._liquid
        if hasattr(source, "colour_lab"):
            lab = source.colour_lab()
        elif callable(source):
            lab = source(self._clock.now())
        else:
            lab = source
        return tuple(float(c) for c in lab)  # type: ignore[return-value]

    def capture(self) -> np.ndarray:
        if self._closed:
            raise CameraError("simulated camera: closed")
        image, mask = render_vial_scene(
            self.liquid_lab_now(),
            self.view,
            (self.width, self.height),
            self.noise_sd,
            self._rng,
            background=self._background,
        )
        self.last_liquid_mask = mask
        return image

    def close(self) -> None:
        self._closed = True
