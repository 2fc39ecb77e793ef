"""Chemistry models against the paper's numbers: titration, heating mantle, gold reduction."""

import math
import os

import numpy as np
import pytest

from bt_lab.clock import SimulatedClock
from bt_lab.config.lab import load_lab
from bt_lab.drivers.colour import delta_e, vial_colour
from bt_lab.drivers.titration import find_inflections, ph_first_derivative
from bt_lab.sim.camera import SimulatedCamera, VialView
from bt_lab.sim.chemistry import (
    GOLD_END_LAB,
    GOLD_START_LAB,
    REFERENCE_MIX,
    GoldMix,
    GoldReduction,
    HeatingMantle,
    TitrationFlask,
    TitrationModel,
    gold_colour_lab,
)
from bt_lab.sim.world import SimWorld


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
    clock = SimulatedClock()
    mantle = HeatingMantle(clock, room_temperature_c=22.0)
    assert mantle.temperature_c() == pytest.approx(22.0)
    mantle.set_relay(True)
    to_45 = mantle.time_to_reach_s(45.0)
    assert 8 * 60 < to_45 < 40 * 60
    clock.advance_to(to_45 - 60.0)
    assert mantle.temperature_c() < 45.0
    clock.advance_to(to_45)
    assert mantle.temperature_c() == pytest.approx(45.0, abs=1e-9)
    mantle.set_relay(False)
    clock.advance(600.0)
    cooled = mantle.temperature_c()
    assert 22.0 < cooled < 45.0
    clock.advance(10 * 3600.0)
    assert mantle.temperature_c() == pytest.approx(22.0, abs=0.01)
    assert mantle.time_to_reach_s(45.0) == math.inf


def test_relay_switched_at_a_past_time_integrates_as_if_switched_then():
    a_clock, b_clock = SimulatedClock(), SimulatedClock()
    on_time, off_time = HeatingMantle(a_clock), HeatingMantle(b_clock)
    on_time.set_relay(True)
    a_clock.advance_to(600.0)
    on_time.set_relay(False)
    b_clock.advance_to(0.0)
    off_time.set_relay(True)
    b_clock.advance_to(900.0)
    off_time.set_relay(False, at_s=600.0)  # the emulator reports the switch late
    a_clock.advance_to(1200.0)
    b_clock.advance_to(1200.0)
    assert on_time.temperature_c() == pytest.approx(off_time.temperature_c(), abs=1e-9)


def test_mantle_integration_is_exact_whatever_the_clock_steps():
    # Many small steps and one jump give the same temperature: exact between reads.
    a_clock, b_clock = SimulatedClock(), SimulatedClock()
    a, b = HeatingMantle(a_clock), HeatingMantle(b_clock)
    a.set_relay(True)
    b.set_relay(True)
    for i in range(1, 1201):
        a_clock.advance_to(i * 1.5)
        a.temperature_c()
    b_clock.advance_to(1800.0)
    assert a.temperature_c() == pytest.approx(b.temperature_c(), abs=1e-9)
    # First order: T_inf - T decays as exp(-t / tau).
    t_inf = 22.0 + 30.0 / 0.5
    assert b.temperature_c() == pytest.approx(t_inf - (t_inf - 22.0) * math.exp(-1800.0 / 2000.0))


def test_adding_cold_base_cools_and_slows_the_mantle():
    clock = SimulatedClock()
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
    clock = SimulatedClock()
    still = GoldReduction(clock, stirred=False)
    stirred = GoldReduction(clock, stirred=True)
    for hours in (1, 3, 5):
        clock.advance_to(hours * 3600.0)
        assert stirred.progress() > still.progress()
    assert still.progress() > 0.8 and stirred.progress() > 0.99
    assert still.colour_lab()[1] - GOLD_START_LAB[1] > 40  # a* rises strongly


def test_gold_progress_is_exact_across_clock_jumps_and_stirring_changes():
    c1, c2 = SimulatedClock(), SimulatedClock()
    stepped, jumped = GoldReduction(c1), GoldReduction(c2)
    for i in range(1, 361):
        c1.advance_to(i * 10.0)
        stepped.progress()
    c2.advance_to(3600.0)
    assert stepped.progress() == pytest.approx(jumped.progress(), rel=1e-9)
    # Turning the stirrer on at 1 h: slower than stirred from the start, faster than never.
    c3 = SimulatedClock()
    late, never, always = GoldReduction(c3), GoldReduction(c3), GoldReduction(c3, stirred=True)
    c3.advance_to(3600.0)
    late.set_stirred(True)
    c3.advance_to(3 * 3600.0)
    assert never.progress() < late.progress() < always.progress()


def test_stirred_vial_passes_a_delta_e_threshold_earlier_in_camera_images():
    # The inspection loop of the paper, with the simulated camera and vial_colour.
    view = VialView()
    times = {}
    for stirred in (False, True):
        clock = SimulatedClock()
        vial = GoldReduction(clock, stirred=stirred)
        camera = SimulatedCamera(vial, clock, view=view, seed=1)
        first = vial_colour(camera.capture(), view.click_point)
        for minutes in range(0, 6 * 60 + 1, 30):
            clock.advance_to(minutes * 60.0)
            if delta_e(vial_colour(camera.capture(), view.click_point), first) > 20.0:
                times[stirred] = minutes
                break
    assert times[True] < times[False] <= 5 * 60


# --------------------------------------------------------------------------- a chemist's rehearsal
# The simulated chemistry answers the recipe: gold and T-80 volumes, stirring and temperature; the
# titration's volumes and concentrations (docs/chemistry.md).

SIM_LAB = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "devices", "sim_lab.yaml")


def _top_down_tool(point):
    tool = np.diag([1.0, -1.0, -1.0, 1.0])
    tool[:3, 3] = point
    return tool


def _fill_vial(world, clock, doses):
    """Hold vial_a under each dispenser in turn and let ``doses`` ({reagent: mL}) fall into it."""
    spouts = {"KAuCl4": "kaucl4_dispenser", "T-80": "t80_dispenser"}
    vial = world.things["vial_a"]
    world.gripper("close", _top_down_tool(vial.grasp_point + [0.01, 0.0, 0.0]))
    for reagent, ml in doses.items():
        world.arm_moved(_top_down_tool(world.lab.pose(spouts[reagent])[:3, 3] - [0.0, 0.0, 0.05]))
        world.valve_opened(reagent, clock.now())
        world.delivered(reagent, ml, clock.now())
    return vial


def _world_colour_after(doses, hours, lab=None):
    clock = SimulatedClock()
    world = SimWorld(lab or load_lab(SIM_LAB), clock)
    _fill_vial(world, clock, doses)
    start = world.colour_lab("vial_a")
    clock.advance_to(hours * 3600.0)
    return start, world.colour_lab("vial_a")


def test_more_gold_in_the_vial_gives_a_deeper_colour_and_a_larger_delta_e():
    lab = load_lab(SIM_LAB)
    changes, lightness = {}, {}
    for kaucl4_ml in (2.0, 4.0, 6.0):
        start, end = _world_colour_after({"KAuCl4": kaucl4_ml, "T-80": 10.0}, 5.0, lab)
        changes[kaucl4_ml] = delta_e(start, end)
        lightness[kaucl4_ml] = end[0]
    assert changes[2.0] < changes[4.0] < changes[6.0]
    assert changes[6.0] > changes[2.0] + 10.0  # not a rounding difference: a chemist sees it
    assert lightness[2.0] > lightness[4.0] > lightness[6.0]  # deeper ruby with more gold


def test_the_paper_recipe_keeps_its_colour_in_the_world():
    start, end = _world_colour_after({"KAuCl4": 4.0, "T-80": 10.0}, 5.0)
    clock = SimulatedClock()
    reference = GoldReduction(clock)
    clock.advance_to(5 * 3600.0)
    assert delta_e(start, GOLD_START_LAB) < 0.01
    assert delta_e(end, reference.colour_lab()) < 1e-6


def test_less_t80_reduces_slower_and_none_leaves_the_gold_salt_unreduced():
    lab = load_lab(SIM_LAB)
    progress = {}
    for t80_ml in (10.0, 2.0):
        clock = SimulatedClock()
        world = SimWorld(lab, clock)
        vial = _fill_vial(world, clock, {"KAuCl4": 4.0, "T-80": t80_ml})
        clock.advance_to(3 * 3600.0)
        progress[t80_ml] = vial.gold.progress()
    assert progress[10.0] > progress[2.0] + 0.1  # the full dose of reducer has reduced more at 3 h (0.48 against 0.33)
    none_start, none_end = _world_colour_after({"KAuCl4": 4.0}, 5.0, lab)
    assert delta_e(none_start, none_end) < 1e-9  # no reducer: the yellow salt stays as it is
    assert none_end[2] > 20 and none_end[1] < 0  # still pale yellow, not red
    clock = SimulatedClock()
    no_reducer = GoldReduction(clock, mix=GoldMix(t80_ml=0.0))
    clock.advance_to(10 * 3600.0)
    assert no_reducer.progress() == 0.0


def test_gold_added_in_portions_counts_the_gold_already_reduced():
    clock = SimulatedClock()
    vial = GoldReduction(clock, mix=GoldMix(kaucl4_ml=2.0))
    clock.advance_to(3 * 3600.0)
    before = vial.progress()
    vial.set_mix(GoldMix(kaucl4_ml=4.0))  # as much KAuCl4 again, unreduced
    assert vial.progress() == pytest.approx(before / 2.0, rel=1e-9)
    with pytest.raises(ValueError):
        GoldMix(kaucl4_ml=-1.0)
    with pytest.raises(ValueError):
        GoldReduction(clock, temperature_c=150.0)


def test_a_warmer_vial_reduces_faster_and_a_cold_one_slower():
    clock = SimulatedClock()
    room, warm, cold = (GoldReduction(clock, temperature_c=t) for t in (22.0, 40.0, 10.0))
    clock.advance_to(2 * 3600.0)
    assert cold.progress() < room.progress() < warm.progress()
    # Arrhenius with 50 kJ/mol: 18 K warmer is about 3.4x the rate
    k_room, k_warm = room.rates_per_s()[0], warm.rates_per_s()[0]
    assert k_warm / k_room == pytest.approx(math.exp(50_000 / 8.314 * (1 / 295.15 - 1 / 313.15)), rel=1e-9)
    # heating from 1 h on: between always warm and never
    late = GoldReduction(SimulatedClock())
    c = late._clock
    c.advance_to(3600.0)
    late.set_temperature(40.0)
    c.advance_to(2 * 3600.0)
    assert room.progress() < late.progress() < warm.progress()


def test_the_reference_mix_is_the_papers_recipe():
    assert REFERENCE_MIX.volume_ml == 14.0
    assert REFERENCE_MIX.gold_mm == pytest.approx(0.4 * 4 / 14)
    assert REFERENCE_MIX.t80_wt_pct_in_vial == pytest.approx(10 / 14)


def _world_titration(lab, naoh_ml, iron_ml=100.0):
    clock = SimulatedClock()
    world = SimWorld(lab, clock)
    flask = world.things["flask"]
    world._deposit(flask, {"FeSO4": iron_ml}, 0.0, "test")
    ph = []
    for k in range(1, int(naoh_ml / 4.0) + 1):
        world._deposit(flask, {"NaOH": 4.0}, float(k), "test")
        ph.append(world.ph("flask"))
    return np.arange(4.0, 4.0 * len(ph) + 1.0, 4.0), np.array(ph)


def _first_at(volumes, ph, value):
    return float(volumes[np.argmax(ph >= value)])


def test_more_concentrated_base_or_less_iron_reaches_ph_12_sooner():
    import dataclasses

    lab = load_lab(SIM_LAB)
    v, ph = _world_titration(lab, 260.0)
    shipped = _first_at(v, ph, 12.0)
    assert 200.0 <= shipped <= 220.0  # the paper's run, as the magnetite tree sees it
    strong = dataclasses.replace(lab, dispensers={
        **lab.dispensers, "NaOH": dataclasses.replace(lab.dispensers["NaOH"], concentration_mm=900.0)})
    v2, ph2 = _world_titration(strong, 160.0)
    assert _first_at(v2, ph2, 12.0) < 0.6 * shipped  # twice the base: about half the volume
    v3, ph3 = _world_titration(lab, 260.0, iron_ml=50.0)
    assert _first_at(v3, ph3, 12.0) < 0.6 * shipped  # half the iron: about half the base
    # the inflections follow the stoichiometry
    assert find_inflections(v3, ph3)[-1].volume_ml < 0.6 * find_inflections(v, ph)[-1].volume_ml


def test_docs_chemistry_tables_are_what_the_models_print():
    from bt_lab.sim.chemistry import response_tables

    docs = open(os.path.join(os.path.dirname(SIM_LAB), "..", "docs", "chemistry.md"), encoding="utf-8").read()
    for line in response_tables().splitlines():
        assert line in docs, line


def test_the_gold_stock_concentration_is_the_lab_files():
    import dataclasses

    lab = load_lab(SIM_LAB)

    def with_kaucl4_mm(mm):
        return dataclasses.replace(lab, dispensers={
            **lab.dispensers, "KAuCl4": dataclasses.replace(lab.dispensers["KAuCl4"], concentration_mm=mm)})

    doses = {"KAuCl4": 4.0, "T-80": 10.0}
    shipped = _world_colour_after(doses, 5.0, lab)
    unnamed = _world_colour_after(doses, 5.0, with_kaucl4_mm(None))  # no concentration: the paper's 0.4 mM
    stronger = _world_colour_after(doses, 5.0, with_kaucl4_mm(0.8))
    assert delta_e(unnamed[1], shipped[1]) < 1e-9
    assert stronger[1][0] < shipped[1][0] - 5.0 and delta_e(*stronger) > delta_e(*shipped)
