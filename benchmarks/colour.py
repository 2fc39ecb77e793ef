"""Time of vial_colour (segmentation + colour) on 640x480 rendered vials; prints figures.

    python benchmarks/colour.py [repeats]
"""

import sys
import time

import numpy as np

from bt_lab.drivers.colour import delta_e, liquid_mask, vial_colour
from bt_lab.sim.camera import VialView, render_vial_scene
from bt_lab.sim.chemistry import gold_colour_lab


def main(repeats: int = 20) -> None:
    rng = np.random.default_rng(0)
    views = [VialView(), VialView(centre_x=120, bottom_y=470, width=90, height=200),
             VialView(centre_x=330, bottom_y=250, width=60, height=150)]
    for view in views:
        lab = gold_colour_lab(0.5)
        image, _ = render_vial_scene(lab, view, noise_sd=4.0, rng=rng)
        for name, fn in (("vial_colour", lambda image=image, view=view: vial_colour(image, view.click_point)),
                         ("liquid_mask without GrabCut",
                          lambda image=image, view=view: liquid_mask(image, view.click_point, refine=False))):
            fn()
            times = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                fn()
                times.append(time.perf_counter() - t0)
            print(f"{name:28s} vial {int(view.width)}x{int(view.height)} px: median {1e3 * np.median(times):6.1f} ms, "
                  f"max {1e3 * max(times):6.1f} ms over {repeats}")
        print(f"{'':28s} delta E to the rendered colour: {delta_e(vial_colour(image, view.click_point), lab):.2f}")
    t0 = time.perf_counter()
    for _ in range(repeats):
        render_vial_scene(gold_colour_lab(0.5), views[0], rng=rng)
    print(f"render_vial_scene 640x480: {1e3 * (time.perf_counter() - t0) / repeats:.1f} ms per frame")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 20)
