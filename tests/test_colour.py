"""Vial colour: CIELAB conversions, CIEDE2000 against Sharma et al., segmentation on rendered vials."""

import cv2
import numpy as np
import pytest

from bt_lab.drivers.colour import (
    ColourError,
    bgr8_to_lab,
    delta_e,
    lab_to_bgr8,
    lab_to_linear_rgb,
    liquid_mask,
    srgb_to_lab,
    vial_colour,
)
from bt_lab.sim.camera import VialView, _background, render_vial_scene
from bt_lab.sim.chemistry import gold_colour_lab

# Sharma, Wu & Dalal, "The CIEDE2000 color-difference formula: implementation notes,
# supplementary test data, and mathematical observations", Color Res. Appl. 30(1) 2005, Table 1.
SHARMA_PAIRS = [
    ((50.0000, 2.6772, -79.7751), (50.0000, 0.0000, -82.7485), 2.0425),
    ((50.0000, 3.1571, -77.2803), (50.0000, 0.0000, -82.7485), 2.8615),
    ((50.0000, 2.8361, -74.0200), (50.0000, 0.0000, -82.7485), 3.4412),
    ((50.0000, -1.3802, -84.2814), (50.0000, 0.0000, -82.7485), 1.0000),
    ((50.0000, -1.1848, -84.8006), (50.0000, 0.0000, -82.7485), 1.0000),
    ((50.0000, -0.9009, -85.5211), (50.0000, 0.0000, -82.7485), 1.0000),
    ((50.0000, 0.0000, 0.0000), (50.0000, -1.0000, 2.0000), 2.3669),
    ((50.0000, -1.0000, 2.0000), (50.0000, 0.0000, 0.0000), 2.3669),
    ((50.0000, 2.4900, -0.0010), (50.0000, -2.4900, 0.0009), 7.1792),
    ((50.0000, 2.4900, -0.0010), (50.0000, -2.4900, 0.0010), 7.1792),
    ((50.0000, 2.4900, -0.0010), (50.0000, -2.4900, 0.0011), 7.2195),
    ((50.0000, 2.4900, -0.0010), (50.0000, -2.4900, 0.0012), 7.2195),
    ((50.0000, -0.0010, 2.4900), (50.0000, 0.0009, -2.4900), 4.8045),
    ((50.0000, -0.0010, 2.4900), (50.0000, 0.0010, -2.4900), 4.8045),
    ((50.0000, -0.0010, 2.4900), (50.0000, 0.0011, -2.4900), 4.7461),
    ((50.0000, 2.5000, 0.0000), (50.0000, 0.0000, -2.5000), 4.3065),
    ((50.0000, 2.5000, 0.0000), (73.0000, 25.0000, -18.0000), 27.1492),
    ((50.0000, 2.5000, 0.0000), (61.0000, -5.0000, 29.0000), 22.8977),
    ((50.0000, 2.5000, 0.0000), (56.0000, -27.0000, -3.0000), 31.9030),
    ((50.0000, 2.5000, 0.0000), (58.0000, 24.0000, 15.0000), 19.4535),
    ((50.0000, 2.5000, 0.0000), (50.0000, 3.1736, 0.5854), 1.0000),
    ((50.0000, 2.5000, 0.0000), (50.0000, 3.2972, 0.0000), 1.0000),
    ((50.0000, 2.5000, 0.0000), (50.0000, 1.8634, 0.5757), 1.0000),
    ((50.0000, 2.5000, 0.0000), (50.0000, 3.2592, 0.3350), 1.0000),
    ((60.2574, -34.0099, 36.2677), (60.4626, -34.1751, 39.4387), 1.2644),
    ((63.0109, -31.0961, -5.8663), (62.8187, -29.7946, -4.0864), 1.2630),
    ((61.2901, 3.7196, -5.3901), (61.4292, 2.2480, -4.9620), 1.8731),
    ((35.0831, -44.1164, 3.7933), (35.0232, -40.0716, 1.5901), 1.8645),
    ((22.7233, 20.0904, -46.6940), (23.0331, 14.9730, -42.5619), 2.0373),
    ((36.4612, 47.8580, 18.3852), (36.2715, 50.5065, 21.2231), 1.4146),
    ((90.8027, -2.0831, 1.4410), (91.1528, -1.6435, 0.0447), 1.4441),
    ((90.9257, -0.5406, -0.9208), (88.6381, -0.8985, -0.7239), 1.5381),
    ((6.7747, -0.2908, -2.4247), (5.8714, -0.0985, -2.2286), 0.6377),
    ((2.0776, 0.0795, -1.1350), (0.9033, -0.0636, -0.5514), 0.9082),
]


@pytest.mark.parametrize("lab1, lab2, expected", SHARMA_PAIRS)
def test_ciede2000_matches_sharma_table(lab1, lab2, expected):
    # The table gives 4 decimals; both orders must agree (the formula is symmetric).
    assert delta_e(lab1, lab2) == pytest.approx(expected, abs=1e-4)
    assert delta_e(lab2, lab1) == pytest.approx(expected, abs=1e-4)


def test_ciede2000_vectorised_and_zero_for_identical():
    a = np.array([p[0] for p in SHARMA_PAIRS])
    b = np.array([p[1] for p in SHARMA_PAIRS])
    expected = np.array([p[2] for p in SHARMA_PAIRS])
    np.testing.assert_allclose(delta_e(a, b), expected, atol=1e-4)
    assert delta_e((40.0, 30.0, -20.0), (40.0, 30.0, -20.0)) == 0.0
    with pytest.raises(ColourError):
        delta_e((1.0, 2.0), (1.0, 2.0, 3.0))


def test_srgb_to_lab_reference_values():
    # sRGB primaries and white in CIELAB D65 (IEC 61966-2-1 matrix, CIE 1976).
    np.testing.assert_allclose(srgb_to_lab([1.0, 1.0, 1.0]), [100.0, 0.0, 0.0], atol=0.01)
    np.testing.assert_allclose(srgb_to_lab([0.0, 0.0, 0.0]), [0.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(srgb_to_lab([1.0, 0.0, 0.0]), [53.24, 80.09, 67.20], atol=0.02)
    np.testing.assert_allclose(srgb_to_lab([0.0, 1.0, 0.0]), [87.73, -86.18, 83.18], atol=0.02)
    np.testing.assert_allclose(srgb_to_lab([0.0, 0.0, 1.0]), [32.30, 79.19, -107.86], atol=0.02)
    # Mid grey: sRGB 0.5 is 21.4 % luminance, L* 53.39.
    assert srgb_to_lab([0.5, 0.5, 0.5])[0] == pytest.approx(53.39, abs=0.01)


def test_bgr8_to_lab_is_not_opencvs_scaled_lab_and_agrees_with_opencv_float():
    rng = np.random.default_rng(0)
    pixels = rng.integers(0, 256, size=(50, 1, 3), dtype=np.uint8)
    ours = bgr8_to_lab(pixels)
    theirs = cv2.cvtColor(pixels.astype(np.float32) / 255.0, cv2.COLOR_BGR2Lab)
    # OpenCV's float path approximates the sRGB curve; it agrees to a few tenths.
    np.testing.assert_allclose(ours, theirs, atol=0.3)
    scaled = cv2.cvtColor(pixels, cv2.COLOR_BGR2Lab).astype(float)  # L*255/100, a+128, b+128
    assert np.abs(ours[..., 0] * 255 / 100 - scaled[..., 0]).max() < 1.5


def test_lab_round_trip_through_bgr8():
    for lab in [(92.0, -5.0, 32.0), (38.0, 58.0, 30.0), (60.0, -20.0, -30.0)]:
        back = bgr8_to_lab(lab_to_bgr8(lab)[None, None, :])[0, 0]
        assert delta_e(back, lab) < 0.5


def _in_gamut(lab):
    rgb = lab_to_linear_rgb(np.asarray(lab, float))
    return bool(np.all(rgb >= 0) and np.all(rgb <= 1))


COLOURS = [gold_colour_lab(x) for x in (0.0, 0.3, 0.6, 1.0)] + [(60.0, -25.0, -20.0), (70.0, -40.0, 40.0), (30.0, 10.0, -40.0)]
VIEWS = [
    VialView(),
    VialView(centre_x=110, bottom_y=470, width=90, height=200),
    VialView(centre_x=555, bottom_y=300, width=140, height=250, highlight_at=0.4),
    VialView(centre_x=330, bottom_y=250, width=60, height=150, fill_fraction=0.5),
]


# Every colour in two places, every place with several colours (a full grid takes too long).
CASES = [(lab, VIEWS[i % 4]) for i, lab in enumerate(COLOURS)] + [(lab, VIEWS[(i + 2) % 4]) for i, lab in enumerate(COLOURS)]


@pytest.mark.parametrize("lab, view", CASES)
def test_vial_colour_on_rendered_vials(lab, view):
    assert _in_gamut(lab)
    rng = np.random.default_rng(abs(hash((lab, view.centre_x))) % 2**32)
    image, truth = render_vial_scene(lab, view, noise_sd=4.0, rng=rng, clutter=12)
    measured = vial_colour(image, view.click_point)
    # Against the colour the liquid was rendered with, and against the mean of its true pixels.
    assert delta_e(measured, lab) < 3.0
    assert delta_e(measured, bgr8_to_lab(image[truth]).mean(axis=0)) < 3.0
    mask = liquid_mask(image, view.click_point)
    assert (mask & truth).sum() / (mask | truth).sum() > 0.6
    # Nothing outside the vial below the liquid surface (the highlight may be in the mask).
    ys, xs = np.nonzero(mask)
    surface_y = view.bottom_y - view.fill_fraction * view.height - 0.07 * view.width
    assert xs.min() >= view.centre_x - view.width / 2 and xs.max() <= view.centre_x + view.width / 2
    assert ys.min() >= surface_y - 2 and ys.max() <= view.bottom_y


def test_highlight_is_excluded_from_the_colour():
    lab = gold_colour_lab(1.0)
    view = VialView()
    image, truth = render_vial_scene(lab, view, noise_sd=2.0, rng=np.random.default_rng(5), clutter=0)
    # A naive mean over the whole liquid region, highlight included, is far paler.
    h, w = truth.shape
    liquid_box = image[int(view.bottom_y - 0.5 * view.fill_fraction * view.height) : int(view.bottom_y - 20),
                       int(view.centre_x - 0.45 * view.width) : int(view.centre_x + 0.45 * view.width)]
    naive = bgr8_to_lab(liquid_box.reshape(-1, 3)).mean(axis=0)
    measured = vial_colour(image, view.click_point)
    assert delta_e(naive, lab) > 3.0
    assert delta_e(measured, lab) < 2.0


def test_same_coloured_clutter_touching_the_vial_does_not_leak_in():
    lab = gold_colour_lab(0.0)
    view = VialView(wall_px=2.0)
    background = _background((640, 480), 0, np.random.default_rng(0))
    same = np.clip(lab_to_linear_rgb(np.asarray(lab)), 0, 1)
    background[200:470, 375:470] = same  # behind the right wall and beyond
    background[250:400, 150:262] = same  # right against the left wall
    image, truth = render_vial_scene(lab, view, noise_sd=4.0, rng=np.random.default_rng(1), background=background)
    mask = liquid_mask(image, view.click_point)
    assert mask[:, 390:].sum() == 0 and mask[:, :255].sum() == 0
    assert (mask & truth).sum() / (mask | truth).sum() > 0.7
    assert delta_e(vial_colour(image, view.click_point), lab) < 2.0


def test_vial_cut_by_the_image_border():
    lab = (45.0, 50.0, 20.0)
    view = VialView(centre_x=40, bottom_y=478, width=110, height=300)
    image, truth = render_vial_scene(lab, view, rng=np.random.default_rng(2))
    assert delta_e(vial_colour(image, (30, 400)), lab) < 3.0


def test_colour_separates_gold_stages_despite_noise():
    view = VialView()
    measured = []
    for x in (0.0, 0.5, 1.0):
        image, _ = render_vial_scene(gold_colour_lab(x), view, noise_sd=8.0, rng=np.random.default_rng(9))
        measured.append(vial_colour(image, view.click_point))
    assert measured[0][1] < measured[1][1] < measured[2][1]  # a* rises as the gold turns red
    assert delta_e(measured[0], measured[2]) > 30


def test_bad_input_gives_clear_errors():
    image = np.zeros((48, 64, 3), np.uint8)
    with pytest.raises(ColourError, match="outside"):
        vial_colour(image, (64, 10))
    with pytest.raises(ColourError, match="BGR"):
        vial_colour(np.zeros((48, 64), np.uint8), (5, 5))
    with pytest.raises(ColourError, match="uint8"):
        vial_colour(image.astype(float), (5, 5))
    with pytest.raises(ColourError, match="click point"):
        vial_colour(image, "middle")
