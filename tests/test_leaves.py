"""Leaves and decorators with mock devices and a mock planner (bt_lab.testing), on the simulated clock."""

import numpy as np
import pytest
from py_trees.common import Status

from bt_lab.robot import Plan
from bt_lab.testing import MockSkill, TickTimeout, tick_until
from bt_lab.tree.builder import build_tree
from bt_lab.tree.loader import loads_protocol


def tree(ctx, text):
    protocol = loads_protocol("protocol: t\ntree:\n" + text, lab=ctx.bench.lab)
    return build_tree(protocol.root, ctx)


def events(ctx, name):
    return [e for e in ctx.recorder.events if e["event"] == name]


def test_dispense_starts_in_initialise_polls_and_records(run_context, sim_clock):
    root = tree(run_context, "  dispense: {reagent: NaOH, volume: 4 mL}\n")
    disp = run_context.bench.dispensers["NaOH"]
    root.tick_once()
    assert root.status == Status.RUNNING
    assert disp.called("start") == [("start", 4.0)]
    assert tick_until(root, sim_clock) == Status.SUCCESS
    assert sim_clock.now() == pytest.approx(4.0)  # 1 mL/s mock flow: the clock jumped to the end
    started, finished = events(run_context, "action_started")[0], events(run_context, "action_finished")[0]
    assert started["kind"] == finished["kind"] == "dispense"
    assert started["action_id"] == finished["action_id"] == "root"
    assert finished["reagent"] == "NaOH" and finished["volume_ml"] == pytest.approx(4.0)


def test_interrupted_dispense_closes_the_valve(run_context, sim_clock):
    root = tree(run_context, "  timeout:\n    duration: 2 s\n    do:\n      dispense: {reagent: NaOH, volume: 10 mL}\n")
    assert tick_until(root, sim_clock, Status.FAILURE) == Status.FAILURE
    disp = run_context.bench.dispensers["NaOH"]
    assert disp.called("cancel")
    assert disp.last_volume_ml == pytest.approx(2.0)
    assert sim_clock.now() == pytest.approx(2.0)
    assert "timed out" in root.feedback_message
    assert events(run_context, "action_finished")[0]["ok"] is False


def test_dispense_failure_gives_the_device_reason(run_context, sim_clock):
    run_context.bench.dispensers["NaOH"].error = RuntimeError("only 1.00 mL left above the outlet")
    root = tree(run_context, "  dispense: {reagent: NaOH, volume: 4 mL}\n")
    assert tick_until(root, sim_clock, Status.FAILURE) == Status.FAILURE
    assert "only 1.00 mL left" in root.feedback_message
    assert "only 1.00 mL left" in events(run_context, "leaf_failed")[0]["reason"]


def test_relay_switches_and_is_confirmed(run_context, sim_clock):
    root = tree(run_context, "  relay: {name: heater, state: on}\n")
    assert tick_until(root, sim_clock) == Status.SUCCESS
    heater = run_context.bench.lab.relays["heater"].channel
    assert run_context.bench.arduino.relays[heater] is True
    fin = events(run_context, "action_finished")[0]
    assert fin["kind"] == "relay" and fin["relay"] == "heater" and fin["on"] is True


def test_relay_that_does_not_switch_fails(run_context, sim_clock):
    run_context.bench.relays["heater"].fail = True
    root = tree(run_context, "  relay: {name: heater, state: on}\n")
    assert tick_until(root, sim_clock, Status.FAILURE) == Status.FAILURE
    assert "did not switch on" in root.feedback_message


def test_wait_jumps_the_clock(run_context, sim_clock):
    root = tree(run_context, "  wait: 1 h\n")
    assert tick_until(root, sim_clock) == Status.SUCCESS
    assert sim_clock.now() == pytest.approx(3600.0)


def test_wait_until_temperature_polls_the_probe(run_context, sim_clock):
    run_context.bench.probes["thermometer"].values = lambda t: 22.0 + t / 60.0  # 1 degC per minute
    root = tree(run_context, "  wait:\n    until: {temperature_at_least: 45 degC}\n")
    assert tick_until(root, sim_clock) == Status.SUCCESS
    # 23 minutes, found by readings every 10 s (each answered 1 s after the request)
    assert 23 * 60 <= sim_clock.now() <= 23 * 60 + 12


def test_repeat_until_ph_with_a_retried_measurement(run_context, sim_clock):
    bench = run_context.bench
    ph_values = iter(np.linspace(3.0, 13.0, 11))
    bench.probes["ph"].values = lambda t: next(ph_values)
    bench.probes["ph"].drop = {1}  # round 1's measurement drops out; the retry recovers
    root = tree(run_context, (
        "  repeat:\n    until: {ph_at_least: 12}\n    at_most: 20\n    do:\n      sequence:\n"
        "        - dispense: {reagent: NaOH, volume: 4 mL}\n"
        "        - retry:\n            times: 3\n            do: {measure: {probe: ph}}\n"))
    assert tick_until(root, sim_clock) == Status.SUCCESS
    dispenses = [e for e in events(run_context, "action_finished") if e["kind"] == "dispense"]
    ids = [e["action_id"] for e in dispenses]
    assert len(ids) == len(set(ids)) >= 4, ids  # one stable id per round
    assert ids[0].endswith("#r0") and ids[1].endswith("#r1")
    measured = events(run_context, "measurement")
    assert len(measured) >= 4
    # the until check reuses each round's measurement: one probe request per round, plus the first check
    # and the retried read
    assert len(bench.probes["ph"].called("request")) == len(dispenses) + 2


def test_a_probe_error_in_a_condition_fails_with_its_reason(run_context, sim_clock):
    run_context.bench.probes["ph"].fail = True
    root = tree(run_context, "  repeat:\n    until: {ph_at_least: 12}\n    do: {wait: 1 s}\n")
    assert tick_until(root, sim_clock, Status.FAILURE) == Status.FAILURE
    assert "no reading" in root.feedback_message


def test_repeat_until_gives_up_after_at_most(run_context, sim_clock):
    run_context.bench.probes["ph"].values = 5.0
    root = tree(run_context, "  repeat:\n    until: {ph_at_least: 12}\n    at_most: 3\n    do:\n"
                             "      dispense: {reagent: NaOH, volume: 1 mL}\n")
    assert tick_until(root, sim_clock, Status.FAILURE) == Status.FAILURE
    assert len(run_context.bench.dispensers["NaOH"].called("start")) == 3
    assert "after 3 rounds" in root.feedback_message


def test_guard_stops_the_child_when_the_condition_fails(run_context, sim_clock):
    run_context.bench.probes["thermometer"].values = lambda t: 60.0 + t  # overheating
    root = tree(run_context, "  guard:\n    while: {temperature_below: 80 degC}\n    do:\n"
                             "      dispense: {reagent: NaOH, volume: 100 mL}\n")
    assert tick_until(root, sim_clock, Status.FAILURE) == Status.FAILURE
    assert run_context.bench.dispensers["NaOH"].called("cancel")
    assert sim_clock.now() < 30


def test_skill_leaf_plans_with_the_lab_pose_and_runs_the_motion(run_context, sim_clock):
    skill = run_context.skills["pick"]
    root = tree(run_context, "  pick: {object: beaker_pick}\n")
    assert tick_until(root, sim_clock) == Status.SUCCESS
    (call,) = skill.called("plan")
    pose = run_context.bench.lab.objects["beaker_pick"].pose
    np.testing.assert_allclose(call[1]["object"], pose.round(6))
    assert run_context.bench.robot.called("start")
    fin = events(run_context, "action_finished")[0]
    assert fin["kind"] == "motion" and fin["skill"] == "pick" and fin["object"] == "beaker_pick"


def test_a_skill_or_a_capture_on_a_lab_without_its_device_fails_saying_so(run_context, sim_clock):
    run_context.bench.robot, run_context.bench.camera = None, None
    pick = tree(run_context, "  pick: {object: beaker_pick}\n")
    assert tick_until(pick, sim_clock, Status.FAILURE) == Status.FAILURE
    assert "pick needs an arm, and the lab has none" in pick.feedback_message
    capture = tree(run_context, "  capture: {name: x}\n")
    assert tick_until(capture, sim_clock, Status.FAILURE) == Status.FAILURE
    assert "capture x: the lab has no camera" in capture.feedback_message


def test_skill_leaf_names_a_second_demonstration(run_context, sim_clock):
    root = tree(run_context, "  stirrer: {object: stir_plate, skill: stirrer_magnetite}\n")
    assert tick_until(root, sim_clock) == Status.SUCCESS
    assert run_context.skills["stirrer_magnetite"].called("plan")
    assert not run_context.skills["stirrer"].called("plan")


def test_skill_leaf_reports_the_planner_failure(run_context, sim_clock):
    failed = Plan(False, np.zeros((1, 7)), failure="unreachable", message="the goal is 1.2 m from the shoulder")
    run_context.skills["pour"] = MockSkill("pour", plan=failed)
    root = tree(run_context, "  pour: {object: flask}\n")
    assert tick_until(root, sim_clock, Status.FAILURE) == Status.FAILURE
    assert "unreachable" in root.feedback_message and "1.2 m" in root.feedback_message
    assert not run_context.bench.robot.called("start")


def test_interrupted_motion_stops_the_arm(run_context, sim_clock):
    run_context.bench.robot.seconds_per_row = 100.0
    root = tree(run_context, "  timeout:\n    duration: 5 s\n    do: {place: {object: beaker_pick}}\n")
    assert tick_until(root, sim_clock, Status.FAILURE) == Status.FAILURE
    assert run_context.bench.robot.called("stop")


def test_arm_failure_is_the_leaf_reason(run_context, sim_clock):
    run_context.bench.robot.fail_with = "protective stop (robot-stop)"
    root = tree(run_context, "  pick: {object: beaker_pick}\n")
    assert tick_until(root, sim_clock, Status.FAILURE) == Status.FAILURE
    assert "protective stop" in root.feedback_message


def test_capture_measures_colour_and_colour_changed(run_context, sim_clock):
    clock = sim_clock
    bench = run_context.bench
    vial = next(iter(bench.lab.vials))
    x, y = bench.vials[vial]

    def frame(t):
        img = np.full((480, 640, 3), 200, dtype=np.uint8)
        red = min(1.0, t / 7200.0)
        img[y - 40:y + 40, x - 25:x + 25] = (60 * (1 - red) + 30 * red, 200 * (1 - red) + 30 * red,
                                             220 * (1 - red) + 160 * red)
        return img

    bench.camera.frame = frame
    root = tree(run_context, (
        "  sequence:\n"
        f"    - capture: {{name: first, vial: {vial}}}\n"
        f"    - invert: {{do: {{colour_changed: {{vial: {vial}, delta_e: 10}}}}}}\n"
        "    - wait: 2 h\n"
        f"    - capture: {{name: later, vial: {vial}}}\n"
        f"    - colour_changed: {{vial: {vial}, delta_e: 10}}\n"))
    assert tick_until(root, clock) == Status.SUCCESS
    images = [e for e in events(run_context, "action_finished") if e["kind"] == "image"]
    assert len(images) == 2 and images[1]["delta_e"] > 10
    assert len(run_context.colours[vial]) == 2


def test_camera_failure_is_reported(run_context, sim_clock):
    run_context.bench.camera.fail = True
    vial = next(iter(run_context.bench.lab.vials))
    root = tree(run_context, f"  capture: {{name: x, vial: {vial}}}\n")
    assert tick_until(root, sim_clock, Status.FAILURE) == Status.FAILURE
    assert "camera failed" in root.feedback_message


def test_elapsed_and_parallel(run_context, sim_clock):
    root = tree(run_context, (
        "  parallel:\n    policy: all\n    children:\n      - wait: 10 min\n"
        "      - relay: {name: stir_plate, state: on}\n"))
    assert tick_until(root, sim_clock) == Status.SUCCESS
    assert sim_clock.now() == pytest.approx(600)
    check = tree(run_context, "  elapsed: {at_least: 5 min}\n")
    assert tick_until(check, sim_clock) == Status.SUCCESS


def test_tick_until_says_what_happened(run_context, sim_clock):
    root = tree(run_context, "  wait: 1 h\n")
    with pytest.raises(TickTimeout, match="still RUNNING"):
        tick_until(root, sim_clock, max_time_s=60)


def test_a_pause_defers_new_actions_and_lets_running_ones_finish(run_context, sim_clock):
    from bt_lab.run.runner import Runner

    root = tree(run_context, "  sequence:\n    - dispense: {reagent: NaOH, volume: 4 mL}\n"
                             "    - dispense: {reagent: FeSO4, volume: 4 mL}\n")
    runner = Runner(root, sim_clock)
    runner.tick()  # the NaOH dose is under way
    run_context.pausing = True
    for _ in range(20):
        runner.wait()
        runner.tick()
    naoh, feso4 = run_context.bench.dispensers["NaOH"], run_context.bench.dispensers["FeSO4"]
    assert naoh.called("start") and not naoh.busy  # the running dose finished
    assert not feso4.called("start")  # the next one waits for the pause to end
    assert runner.next_deadline() is None  # a deferred leaf has nothing on the clock
    run_context.pausing = False
    assert tick_until(root, sim_clock) == Status.SUCCESS
    assert feso4.called("start") == [("start", 4.0)]


@pytest.mark.parametrize("make_clock", ["simulated", "scaled"])
def test_the_runner_moves_the_clock_past_a_leaf_not_ready_at_its_own_deadline(make_clock):
    """A leaf whose deadline is now but which is ready only after it (float rounding, a device a hair
    late): a scaled clock moves only when the runner sleeps, so a sleep until 'now' left it standing and
    the run spun for ever. The runner moves any clock on by at least its least step."""
    import py_trees

    from bt_lab.clock import ScaledClock, SimulatedClock
    from bt_lab.run.runner import MIN_STEP_S, Runner

    clock = SimulatedClock() if make_clock == "simulated" else ScaledClock(speed=1000.0)

    class Late(py_trees.behaviour.Behaviour):
        due = 0.5

        def update(self):
            return Status.SUCCESS if clock.now() > self.due else Status.RUNNING

        def next_deadline(self):
            return self.due

    runner = Runner(Late("late"), clock)
    runner.tick()
    while clock.now() < Late.due:
        runner.wait()
        runner.tick()
    for _ in range(3):
        if runner.root.status == Status.SUCCESS:
            break
        runner.wait()
        runner.tick()
    assert runner.root.status == Status.SUCCESS
    assert Late.due < clock.now() <= Late.due + 3 * MIN_STEP_S + 0.2
