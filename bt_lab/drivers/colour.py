"""Vial colour: segment the liquid from a click point and measure its colour in CIELAB.

Conventions
-----------
- Images are OpenCV's: ``H x W x 3`` ``uint8`` arrays in **BGR** order, sRGB-encoded.
- A click point ``seed_xy`` is ``(x, y)`` in pixels: column first, then row, origin top left,
  as a mouse click reports it (and as the lab file's ``vials.<name>.click`` stores it).
- CIELAB is CIE 1976 L*a*b* relative to the **D65** white of sRGB, with L* from 0 (black) to
  100 (diffuse white). OpenCV's 8-bit Lab is scaled (L*255/100, a+128, b+128); nothing here uses
  it: conversions go from float sRGB through linear RGB and CIE XYZ (IEC 61966-2-1 matrix).
- Colour differences are CIEDE2000 (``delta_e``), with the parametric factors kL = kC = kH = 1
  unless given, following Sharma, Wu and Dalal, Color Res. Appl. 30(1), 2005.

How the liquid is found (``liquid_mask``)
-----------------------------------------
The paper prompted SAM with the chemist's click. Here, without a learned model:

1. a 5x5 median filter removes sensor noise and keeps the glass edges sharp;
2. the seed colour is the median Lab of a small window around the click;
3. region growing: pixels within ``tolerance`` (CIE76 distance) of the seed colour that are
   connected to the click, after a morphological opening that cuts thin bridges (a leak
   through a gap in the glass outline is rarely wider than a few pixels);
4. GrabCut, started from that region (eroded core: sure liquid; region: probable liquid; a
   ring around it: probable background), pulls in the shaded rims of the liquid that the
   fixed tolerance missed, inside a window around the region only;
5. the component that holds the click is kept, eroded by two pixels away from the glass.

``vial_colour`` then drops the pixels whose colour is far from the region's median (the glass
highlight, the meniscus glint, a stray reflection) and returns the mean Lab of the rest.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

# OpenCV is imported by the functions that segment an image: the colour arithmetic (CIELAB, CIEDE2000)
# that the simulated world and pre-flight use does not pull it in.

Lab = tuple[float, float, float]

#: D65 reference white in CIE XYZ (Y = 1), the white of sRGB.
D65_WHITE_XYZ = np.array([0.95047, 1.0, 1.08883])

# IEC 61966-2-1 (sRGB) linear RGB -> XYZ, D65.
_RGB_TO_XYZ = np.array(
    [
        [0.4124564, 0.3575761, 0.1804375],
        [0.2126729, 0.7151522, 0.0721750],
        [0.0193339, 0.1191920, 0.9503041],
    ]
)
_XYZ_TO_RGB = np.linalg.inv(_RGB_TO_XYZ)

_EPSILON = 216.0 / 24389.0  # CIE: (6/29)^3
_KAPPA = 24389.0 / 27.0  # CIE: (29/3)^3


class ColourError(ValueError):
    """The image or click point cannot give a liquid colour (bad input, nothing segmented)."""


# --------------------------------------------------------------------------- conversions


def srgb_to_linear(srgb: np.ndarray) -> np.ndarray:
    """sRGB-encoded values in [0, 1] -> linear-light values in [0, 1] (IEC 61966-2-1)."""
    c = np.asarray(srgb, dtype=float)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(linear: np.ndarray) -> np.ndarray:
    """Linear-light values in [0, 1] -> sRGB-encoded values in [0, 1]; clips out-of-gamut."""
    c = np.clip(np.asarray(linear, dtype=float), 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1.0 / 2.4) - 0.055)


def linear_rgb_to_lab(rgb: np.ndarray) -> np.ndarray:
    """Linear RGB (``... x 3``, R, G, B order, [0, 1]) -> CIELAB (D65), same leading shape."""
    xyz = np.asarray(rgb, dtype=float) @ _RGB_TO_XYZ.T
    t = xyz / D65_WHITE_XYZ
    f = np.where(t > _EPSILON, np.cbrt(t), (_KAPPA * t + 16.0) / 116.0)
    lab = np.empty_like(f)
    lab[..., 0] = 116.0 * f[..., 1] - 16.0
    lab[..., 1] = 500.0 * (f[..., 0] - f[..., 1])
    lab[..., 2] = 200.0 * (f[..., 1] - f[..., 2])
    return lab


def lab_to_linear_rgb(lab: np.ndarray) -> np.ndarray:
    """CIELAB (D65, ``... x 3``) -> linear RGB (R, G, B order); not clipped to the gamut."""
    lab = np.asarray(lab, dtype=float)
    fy = (lab[..., 0] + 16.0) / 116.0
    fx = fy + lab[..., 1] / 500.0
    fz = fy - lab[..., 2] / 200.0
    f = np.stack([fx, fy, fz], axis=-1)
    t = np.where(f**3 > _EPSILON, f**3, (116.0 * f - 16.0) / _KAPPA)
    xyz = t * D65_WHITE_XYZ
    return xyz @ _XYZ_TO_RGB.T


def srgb_to_lab(srgb: np.ndarray) -> np.ndarray:
    """sRGB-encoded float values in [0, 1] (R, G, B order, ``... x 3``) -> CIELAB (D65)."""
    return linear_rgb_to_lab(srgb_to_linear(srgb))


def lab_to_srgb(lab: np.ndarray) -> np.ndarray:
    """CIELAB (D65) -> sRGB-encoded float values in [0, 1] (R, G, B order), clipped."""
    return linear_to_srgb(lab_to_linear_rgb(lab))


_LINEAR_OF_BYTE = srgb_to_linear(np.arange(256) / 255.0)


def bgr8_to_lab(image_bgr: np.ndarray) -> np.ndarray:
    """An OpenCV ``uint8`` BGR image (or pixel array ``... x 3``) -> float CIELAB (D65)."""
    img = np.asarray(image_bgr)
    if img.dtype == np.uint8:
        return linear_rgb_to_lab(_LINEAR_OF_BYTE[img[..., ::-1]])
    return srgb_to_lab(img[..., ::-1].astype(float) / 255.0)


def lab_to_bgr8(lab: Sequence[float] | np.ndarray) -> np.ndarray:
    """CIELAB (D65) -> ``uint8`` BGR (rounded, clipped to the sRGB gamut)."""
    rgb = lab_to_srgb(np.asarray(lab, dtype=float))
    return np.round(rgb[..., ::-1] * 255.0).astype(np.uint8)


# --------------------------------------------------------------------------- CIEDE2000


def delta_e(lab1, lab2, k_l: float = 1.0, k_c: float = 1.0, k_h: float = 1.0):
    """CIEDE2000 colour difference between two CIELAB colours.

    ``lab1`` and ``lab2`` are ``(L, a, b)`` triples or arrays ``... x 3`` that broadcast. Returns
    a float for two triples, else an array. Follows Sharma, Wu and Dalal (2005) exactly,
    including their conventions for hue angles where a chroma is zero. One unit is roughly a
    just-noticeable difference; a change from pale yellow to ruby red is several tens.
    """
    c1 = np.asarray(lab1, dtype=float)
    c2 = np.asarray(lab2, dtype=float)
    if c1.shape[-1:] != (3,) or c2.shape[-1:] != (3,):
        raise ColourError(f"delta_e needs (L, a, b) triples, got shapes {c1.shape} and {c2.shape}")
    l1, a1, b1 = c1[..., 0], c1[..., 1], c1[..., 2]
    l2, a2, b2 = c2[..., 0], c2[..., 1], c2[..., 2]

    c_ab_mean = 0.5 * (np.hypot(a1, b1) + np.hypot(a2, b2))
    g = 0.5 * (1.0 - np.sqrt(c_ab_mean**7 / (c_ab_mean**7 + 25.0**7)))
    a1p, a2p = (1.0 + g) * a1, (1.0 + g) * a2
    c1p, c2p = np.hypot(a1p, b1), np.hypot(a2p, b2)
    h1p = np.where(c1p == 0, 0.0, np.degrees(np.arctan2(b1, a1p)) % 360.0)
    h2p = np.where(c2p == 0, 0.0, np.degrees(np.arctan2(b2, a2p)) % 360.0)

    dlp = l2 - l1
    dcp = c2p - c1p
    dh = h2p - h1p
    dh = np.where(dh > 180.0, dh - 360.0, np.where(dh < -180.0, dh + 360.0, dh))
    dh = np.where(c1p * c2p == 0, 0.0, dh)
    dhp = 2.0 * np.sqrt(c1p * c2p) * np.sin(np.radians(dh) / 2.0)

    lp_mean = 0.5 * (l1 + l2)
    cp_mean = 0.5 * (c1p + c2p)
    h_sum = h1p + h2p
    hp_mean = np.where(
        np.abs(h1p - h2p) <= 180.0,
        0.5 * h_sum,
        np.where(h_sum < 360.0, 0.5 * (h_sum + 360.0), 0.5 * (h_sum - 360.0)),
    )
    hp_mean = np.where(c1p * c2p == 0, h_sum, hp_mean)

    t = (
        1.0
        - 0.17 * np.cos(np.radians(hp_mean - 30.0))
        + 0.24 * np.cos(np.radians(2.0 * hp_mean))
        + 0.32 * np.cos(np.radians(3.0 * hp_mean + 6.0))
        - 0.20 * np.cos(np.radians(4.0 * hp_mean - 63.0))
    )
    d_theta = 30.0 * np.exp(-(((hp_mean - 275.0) / 25.0) ** 2))
    r_c = 2.0 * np.sqrt(cp_mean**7 / (cp_mean**7 + 25.0**7))
    s_l = 1.0 + 0.015 * (lp_mean - 50.0) ** 2 / np.sqrt(20.0 + (lp_mean - 50.0) ** 2)
    s_c = 1.0 + 0.045 * cp_mean
    s_h = 1.0 + 0.015 * cp_mean * t
    r_t = -np.sin(np.radians(2.0 * d_theta)) * r_c

    dl = dlp / (k_l * s_l)
    dc = dcp / (k_c * s_c)
    dhh = dhp / (k_h * s_h)
    de = np.sqrt(dl**2 + dc**2 + dhh**2 + r_t * dc * dhh)
    return float(de) if de.ndim == 0 else de


# --------------------------------------------------------------------------- segmentation


def _check_image_and_seed(image_bgr, seed_xy) -> tuple[np.ndarray, int, int]:
    img = np.asarray(image_bgr)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ColourError(f"expected a H x W x 3 BGR image, got an array of shape {img.shape}")
    if img.dtype != np.uint8:
        raise ColourError(f"expected a uint8 BGR image, got dtype {img.dtype}")
    try:
        x, y = (int(round(float(v))) for v in seed_xy)
    except (TypeError, ValueError):
        raise ColourError(f"click point must be (x, y) in pixels, got {seed_xy!r}") from None
    h, w = img.shape[:2]
    if not (0 <= x < w and 0 <= y < h):
        raise ColourError(f"click point ({x}, {y}) lies outside the {w}x{h} image")
    return np.ascontiguousarray(img), x, y


def _component_at(mask: np.ndarray, x: int, y: int) -> np.ndarray:
    """The 4-connected component of a boolean mask that holds (x, y), or an empty mask."""
    import cv2
    if not mask[y, x]:
        return np.zeros_like(mask)
    _, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=4)
    return labels == labels[y, x]


def _grow_region(lab: np.ndarray, x: int, y: int, seed_lab: np.ndarray, tolerance: float) -> np.ndarray:
    import cv2

    close = np.linalg.norm(lab - seed_lab, axis=-1) < tolerance
    opened = cv2.morphologyEx(close.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)) > 0
    region = _component_at(opened, x, y)
    if not region.any():  # the click sat on a thin feature the opening removed
        region = _component_at(close, x, y)
    return region


def _grabcut_refine(image: np.ndarray, region: np.ndarray, x: int, y: int, iterations: int) -> np.ndarray:
    import cv2

    h, w = region.shape
    ys, xs = np.nonzero(region)
    y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
    my, mx = max(8, (y1 - y0) // 4), max(8, (x1 - x0) // 4)
    y0, y1, x0, x1 = max(0, y0 - my), min(h, y1 + my), max(0, x0 - mx), min(w, x1 + mx)

    sub_region = region[y0:y1, x0:x1]
    mask = np.full(sub_region.shape, cv2.GC_PR_BGD, np.uint8)
    ring = cv2.dilate(sub_region.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
    mask[~ring] = cv2.GC_BGD
    mask[ring & ~sub_region] = cv2.GC_PR_BGD
    mask[sub_region] = cv2.GC_PR_FGD
    core = cv2.erode(sub_region.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    mask[core] = cv2.GC_FGD
    mask[y - y0, x - x0] = cv2.GC_FGD
    # BGD outside the ring keeps GrabCut local, but it then has few background samples when
    # the region touches the window border; make sure both models have pixels.
    if not (mask == cv2.GC_BGD).any() and not (mask == cv2.GC_PR_BGD).any():
        return region

    bgd_model = np.zeros((1, 65), np.float64)
    fgd_model = np.zeros((1, 65), np.float64)
    try:
        # the rect is unused with GC_INIT_WITH_MASK
        cv2.grabCut(image[y0:y1, x0:x1], mask, (0, 0, 0, 0), bgd_model, fgd_model, iterations,
                    cv2.GC_INIT_WITH_MASK)
    except cv2.error:
        return region
    refined = np.zeros_like(region)
    refined[y0:y1, x0:x1] = (mask == cv2.GC_FGD) | (mask == cv2.GC_PR_FGD)
    refined = _component_at(refined, x, y)
    return refined if refined.sum() >= 0.5 * region.sum() else region


def liquid_mask(
    image_bgr: np.ndarray,
    seed_xy: Sequence[float],
    tolerance: float = 14.0,
    refine: bool = True,
    grabcut_iterations: int = 3,
) -> np.ndarray:
    """Boolean ``H x W`` mask of the liquid that holds the click point ``seed_xy = (x, y)``.

    ``tolerance`` is the CIE76 distance (Lab units) from the seed colour that region growing
    accepts; ``refine`` runs GrabCut from the grown region. Raises ``ColourError`` for a bad
    image or a click point outside it, or when nothing around the click could be segmented.
    """
    import cv2

    img, x, y = _check_image_and_seed(image_bgr, seed_xy)
    smooth = cv2.medianBlur(img, 5)
    lab = bgr8_to_lab(smooth)
    h, w = img.shape[:2]
    r = 3
    window = lab[max(0, y - r) : y + r + 1, max(0, x - r) : x + r + 1].reshape(-1, 3)
    seed_lab = np.median(window, axis=0)

    region = _grow_region(lab, x, y, seed_lab, tolerance)
    # A region that floods most of the frame leaked into the background: tighten and retry.
    tol = tolerance
    while region.sum() > 0.5 * h * w and tol > 3.0:
        tol *= 0.6
        region = _grow_region(lab, x, y, seed_lab, tol)
    if region.sum() < 9:
        raise ColourError(f"no liquid region found around the click point ({x}, {y})")

    if refine:
        region = _grabcut_refine(smooth, region, x, y, grabcut_iterations)
    eroded = cv2.erode(region.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    if eroded.sum() >= max(9, 0.2 * region.sum()):
        region = eroded
    return region


def vial_colour(image_bgr: np.ndarray, seed_xy: Sequence[float]) -> Lab:
    """Mean colour ``(L, a, b)`` (CIELAB, D65, L in 0..100) of the liquid under the click point.

    ``image_bgr`` is an OpenCV ``uint8`` BGR image; ``seed_xy = (x, y)`` is a pixel inside the
    liquid. The liquid is segmented with ``liquid_mask``; pixels whose colour lies far from the
    region's median (highlights, glints) are dropped before averaging. Raises ``ColourError``.
    """
    import cv2

    mask = liquid_mask(image_bgr, seed_xy)
    smooth = cv2.medianBlur(np.ascontiguousarray(image_bgr), 5)
    pixels = bgr8_to_lab(smooth[mask])
    median = np.median(pixels, axis=0)
    dist = np.linalg.norm(pixels - median, axis=1)
    spread = 1.4826 * np.median(np.abs(dist - np.median(dist)))  # MAD, as a sigma
    keep = dist <= max(np.median(dist) + 3.0 * spread, 3.0)
    mean = pixels[keep].mean(axis=0)
    return (float(mean[0]), float(mean[1]), float(mean[2]))
