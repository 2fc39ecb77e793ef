"""Chemistry models against the paper's numbers: titration, heating mantle, gold reduction."""

import math

import numpy as np
import pytest

from bt_lab.drivers.colour import delta_e
from bt_lab.drivers.titration import find_inflections, ph_first_derivative
from bt_lab.sim.camera import SimulatedCamera, VialView
from bt_lab.drivers.colour import vial_colour
from bt_lab.sim.chemistry import (
    GOLD_END_LAB,
    GOLD_START_LAB,
    GoldReduction,
    HeatingMantle,
    TitrationFlask,
    TitrationModel,
    gold_colour_lab,
)


class FakeClock:
    """A simulated clock that only moves when told to."""

    def __init__(self, t=0.0):
        self.t = float(t)

    def now(self):
        return self.t


def titrate(model, step_ml=4.0, stop_ph=12.0, noise_sd=0.0, drift=0.0, seed=0, max_additions=200):
    """The paper's loop: add a portion of NaOH, read the pH, stop at pH 12."""
    rng = np.random.default_rng(seed)
    flask = TitrationFlask(model)
    volumes, ph = [0.0], [flask.ph() + rng.normal(0, noise_sd)]
    for _ in range(max_additions):
        flask.add_naoh(step_ml * (1.0 + drift * rng.standard_normal()))
        volumes.append(flask.naoh_added_ml)
        ph.append(flask.ph() + rng.normal(0, noise_sd))
        if ph[-1] >= stop_ph:
            break
    return np.array(volumes), np.array(ph)


# --------------------------------------------------------------------------- titration


def test_paper_titration_two_inflections_near_4_2_and_10_4():
    volumes, ph = titrate(TitrationModel())  # 100 mL 0.45 M FeSO4, 0.45 M NaOH, 4 mL portions
    found = find_inflections(volumes, ph)
    assert len(found) == 2
    first, second = found
    assert first.ph == pytest.approx(4.2, abs=0.4)
    assert second.ph == pytest.approx(10.4, abs=0.4)
    assert first.volume_ml < 20.0  # "immediately as sodium hydroxide is added"
    assert 190.0 < second.volume_ml < 210.0


def test_fine_curve_inflections_are_close_to_the_paper():
    model = TitrationModel()
    v = np.arange(0.0, 240.0, 0.1)
    found = find_inflections(v, model.ph(v))
    assert [round(f.ph, 1) for f in found] == [pytest.approx(4.2, abs=0.15), pytest.approx(10.4, abs=0.15)]


def test_ph_12_reached_at_a_stoichiometric_volume():
    model = TitrationModel()
    volumes, ph = titrate(model)
    assert ph[-1] >= 12.0 and ph[-2] < 12.0
    # Fe2+ + 2 OH-: 0.045 mol Fe needs 0.09 mol OH- = 200 mL of 0.45 M; Fe(III) adds a little.
    assert model.iron_mol == pytest.approx(0.045)
    assert model.equivalence_volumes_ml[1] == pytest.approx(203.0, abs=0.5)
    assert 200.0 <= volumes[-1] <= 220.0
    assert np.all(np.diff(ph) > 0)  # pH only rises as base is added
    assert ph.max() < 13.0 and model.ph(400.0) > 12.5  # keeps rising towards the base's pH


def test_inflections_survive_probe_noise_and_dispenser_drift():
    for seed in range(5):
        volumes, ph = titrate(TitrationModel(), noise_sd=0.02, drift=0.05, seed=seed)
        found = find_inflections(volumes, ph)
        assert len(found) == 2, (seed, found)
        assert abs(found[0].ph - 4.2) < 0.4 and abs(found[1].ph - 10.4) < 0.4, (seed, found)


def test_pkw_at_45_degc_moves_the_end_point_later():
    warm = TitrationModel(pkw=13.4)
    v_warm, _ = titrate(warm)
    v_cold, _ = titrate(TitrationModel())
    assert v_warm[-1] > v_cold[-1] + 8.0


def test_titration_model_rejects_bad_input():
    with pytest.raises(ValueError):
        TitrationModel().ph(-1.0)
    with pytest.raises(ValueError):
        TitrationModel(ferric_fraction=1.5)
    with pytest.raises(ValueError):
        TitrationFlask().add_naoh(float("nan"))


def test_first_derivative_and_inflection_input_checks():
    v = np.array([0.0, 1.0, 2.0, 4.0])
    np.testing.assert_allclose(ph_first_derivative(v, 3.0 + 0.5 * v), 0.5)
    assert find_inflections(v, np.full(4, 7.0)) == []
    with pytest.raises(ValueError, match="increase"):
        find_inflections([0.0, 2.0, 2.0], [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="same length"):
        find_inflections([0.0, 1.0, 2.0], [1.0, 2.0])
    with pytest.raises(ValueError, match="three"):
        find_inflections([0.0, 1.0], [1.0, 2.0])


def test_single_sharp_step_gives_one_inflection_at_its_middle():
    v = np.arange(0.0, 50.0, 1.0)
    ph = 4.0 + 6.0 / (1.0 + np.exp(-(v - 25.3) / 0.8))
    (step,) = find_inflections(v, ph)
    assert step.volume_ml == pytest.approx(25.3, abs=0.3)
    assert step.ph == pytest.approx(7.0, abs=0.3)


# --------------------------------------------------------------------------- heating


def test_mantle_reaches_45_degc_in_tens_of_minutes_and_cools_when_off():
    clock = FakeClock()
    mantle = HeatingMantle(clock, room_temperature_c=22.0)
    assert mantle.temperature_c() == pytest.approx(22.0)
    mantle.set_relay(True)
    to_45 = mantle.time_to_reach_s(45.0)
    assert 8 * 60 < to_45 < 40 * 60
    clock.t = to_45 - 60.0
    assert mantle.temperature_c() < 45.0
    clock.t = to_45
    assert mantle.temperature_c() == pytest.approx(45.0, abs=1e-9)
    mantle.set_relay(False)
    clock.t += 600.0
    cooled = mantle.temperature_c()
    assert 22.0 < cooled < 45.0
    clock.t += 10 * 3600.0
    assert mantle.temperature_c() == pytest.approx(22.0, abs=0.01)
    assert mantle.time_to_reach_s(45.0) == math.inf


def test_relay_switched_at_a_past_time_integrates_as_if_switched_then():
    a_clock, b_clock = FakeClock(), FakeClock()
    on_time, off_time = HeatingMantle(a_clock), HeatingMantle(b_clock)
    on_time.set_relay(True)
    a_clock.t = 600.0
    on_time.set_relay(False)
    b_clock.t = 0.0
    off_time.set_relay(True)
    b_clock.t = 900.0
    off_time.set_relay(False, at_s=600.0)  # the emulator reports the switch late
    a_clock.t = 1200.0
    b_clock.t = 1200.0
    assert on_time.temperature_c() == pytest.approx(off_time.temperature_c(), abs=1e-9)


def test_mantle_integration_is_exact_whatever_the_clock_steps():
    # Many small steps and one jump give the same temperature: exact between reads.
    a_clock, b_clock = FakeClock(), FakeClock()
    a, b = HeatingMantle(a_clock), HeatingMantle(b_clock)
    a.set_relay(True)
    b.set_relay(True)
    for i in range(1, 1201):
        a_clock.t = i * 1.5
        a.temperature_c()
    b_clock.t = 1800.0
    assert a.temperature_c() == pytest.approx(b.temperature_c(), abs=1e-9)
    # First order: T_inf - T decays as exp(-t / tau).
    t_inf = 22.0 + 30.0 / 0.5
    assert b.temperature_c() == pytest.approx(t_inf - (t_inf - 22.0) * math.exp(-1800.0 / 2000.0))


def test_adding_cold_base_cools_and_slows_the_mantle():
    clock = FakeClock()
    mantle = HeatingMantle(clock, temperature_c=45.0)
    tau = mantle.time_constant_s
    mantle.add_liquid(100.0, temperature_c=22.0)
    assert 22.0 < mantle.temperature_c() < 45.0
    assert mantle.time_constant_s > tau


# --------------------------------------------------------------------------- gold


def test_gold_colour_goes_from_pale_yellow_to_ruby_red():
    start, end = gold_colour_lab(0.0), gold_colour_lab(1.0)
    assert delta_e(start, GOLD_START_LAB) < 0.01 and delta_e(end, GOLD_END_LAB) < 0.01
    assert start[0] > 85 and start[2] > 20 and abs(start[1]) < 10  # light, yellow, not red
    assert end[1] > 45 and end[0] < 50  # strongly red, darker
    a_star = [gold_colour_lab(x)[1] for x in np.linspace(0, 1, 11)]
    # a* rises all the way but for a flat last tenth (the colloid's own red dominates there).
    assert np.all(np.diff(a_star)[:-1] > 0) and a_star[-1] > max(a_star) - 0.5


def test_stirred_vial_reduces_faster_and_both_redden_over_5_hours():
    clock = FakeClock()
    still = GoldReduction(clock, stirred=False)
    stirred = GoldReduction(clock, stirred=True)
    for hours in (1, 3, 5):
        clock.t = hours * 3600.0
        assert stirred.progress() > still.progress()
    assert still.progress() > 0.8 and stirred.progress() > 0.99
    assert still.colour_lab()[1] - GOLD_START_LAB[1] > 40  # a* rises strongly


def test_gold_progress_is_exact_across_clock_jumps_and_stirring_changes():
    c1, c2 = FakeClock(), FakeClock()
    stepped, jumped = GoldReduction(c1), GoldReduction(c2)
    for i in range(1, 361):
        c1.t = i * 10.0
        stepped.progress()
    c2.t = 3600.0
    assert stepped.progress() == pytest.approx(jumped.progress(), rel=1e-9)
    # Turning the stirrer on at 1 h: slower than stirred from the start, faster than never.
    c3 = FakeClock()
    late, never, always = GoldReduction(c3), GoldReduction(c3), GoldReduction(c3, stirred=True)
    c3.t = 3600.0
    late.set_stirred(True)
    c3.t = 3 * 3600.0
    assert never.progress() < late.progress() < always.progress()


def test_stirred_vial_passes_a_delta_e_threshold_earlier_in_camera_images():
    # The inspection loop of the paper, with the simulated camera and vial_colour.
    clock = FakeClock()
    view = VialView()
    times = {}
    for stirred in (False, True):
        clock.t = 0.0
        vial = GoldReduction(clock, stirred=stirred)
        camera = SimulatedCamera(vial, clock, view=view, seed=1)
        first = vial_colour(camera.capture(), view.click_point)
        for minutes in range(0, 6 * 60 + 1, 30):
            clock.t = minutes * 60.0
            if delta_e(vial_colour(camera.capture(), view.click_point), first) > 20.0:
                times[stirred] = minutes
                break
    assert times[True] < times[False] <= 5 * 60
