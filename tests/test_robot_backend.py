"""Robot backends: the time law, the simulated arm on a simulated clock, and the real adapters driven
against stand-in vendor modules (the arm itself cannot exist here)."""

import sys
import threading
import time
import types

import numpy as np
import pytest

from bt_lab.clock import SimulatedClock
from bt_lab.robot import (
    READY_Q,
    FrankyRobot,
    MotionState,
    Panda,
    PandaPythonRobot,
    RobotError,
    SimulatedRobot,
    check_joint_path,
    make_robot,
    plan_through,
)
from bt_lab.robot.limits import check
from bt_lab.robot.timelaw import trajectory
from bt_lab.robot.timing import PANDA_A_MAX, path_timing, time_parametrise


@pytest.fixture(scope="module")
def panda():
    return Panda()


@pytest.fixture(scope="module")
def pick_plan(panda):
    """Down to a vial, close, up and across, open: two screw motions with a gripper event at each end."""
    G0 = panda.fk(READY_Q)
    G1 = G0.copy()
    G1[:3, 3] += [0.1, 0.1, -0.15]
    G2 = G1.copy()
    G2[:3, 3] += [0.0, -0.2, 0.05]
    plan = plan_through(panda, READY_Q, [G1, G2])
    assert plan.success
    plan.events = [(plan.segment_ends[0], "close"), (plan.segment_ends[1], "open")]
    return plan


def dense_speeds(timed, samples=4001):
    ts = np.linspace(0.0, timed.duration, samples)
    Q = np.array([timed.q_at(t) for t in ts])
    return ts, Q, np.abs(np.diff(Q, axis=0)) / np.diff(ts)[:, None]


def distance_to_polyline(path, q):
    best = np.inf
    for a, b in zip(path[:-1], path[1:]):
        d = b - a
        u = 0.0 if not d.any() else float(np.clip((q - a) @ d / (d @ d), 0.0, 1.0))
        best = min(best, float(np.linalg.norm(a + u * d - q)))
    return best


# -- the time law -------------------------------------------------------------------------------------------

def test_constant_speed_law_hits_the_slowest_joint_limit(panda):
    # Joint 7 (limit 2.61 rad/s) turns 1 rad in 10 steps, joint 1 (2.175 rad/s) 0.5 rad.
    path = np.repeat(READY_Q[None, :], 11, axis=0)
    path[:, 6] += np.linspace(0.0, 1.0, 11)
    path[:, 0] += np.linspace(0.0, 0.5, 11)
    times = time_parametrise(path, panda.v_max, speed_scale=0.3)
    assert times.shape == (11,)
    assert times[-1] == pytest.approx(max(1.0 / (0.3 * 2.61), 0.5 / (0.3 * 2.175)))
    np.testing.assert_allclose(np.diff(times), times[-1] / 10)


def test_trapezoid_of_a_single_joint_move(panda):
    path = np.array([READY_Q, READY_Q + [0.6, 0, 0, 0, 0, 0, 0]])
    v, a = 0.3 * 2.175, 2.0
    timed = path_timing(path, panda.v_max, np.full(7, a), 0.3)
    # Accelerate to v, cruise, brake: T = L / v + v / a when the cruise is reached.
    assert timed.duration == pytest.approx(0.6 / v + v / a)
    assert timed.q_at(timed.duration / 2)[0] == pytest.approx(READY_Q[0] + 0.3)
    np.testing.assert_allclose(timed.velocity_at(timed.duration / 2)[0], v)
    np.testing.assert_allclose(timed.velocity_at(0.5 * v / a)[0], 0.5 * v)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_no_joint_exceeds_its_speed_or_acceleration_between_samples(panda, seed):
    rng = np.random.default_rng(seed)
    steps = rng.normal(0.0, 0.02, size=(60, 7)).cumsum(axis=0) * 0.3
    path = np.clip(READY_Q + np.vstack([np.zeros(7), steps]), panda.q_min, panda.q_max)
    a_max = PANDA_A_MAX * 0.3
    for accel in (None, a_max):
        timed = path_timing(path, panda.v_max, accel, 0.3, stop_rows=[20, 40])
        ts, Q, speeds = dense_speeds(timed)
        assert (speeds <= 0.3 * panda.v_max * (1 + 1e-6)).all()
        assert speeds.max(axis=0).max() > 0.5 * 0.3 * panda.v_max.min()  # not trivially slow
        np.testing.assert_allclose(Q[0], path[0])
        np.testing.assert_allclose(Q[-1], path[-1])
        assert max(distance_to_polyline(path, q) for q in Q[::50]) < 1e-9
        if accel is not None:
            rows = np.floor([timed.row_at(t) for t in ts]).astype(int)
            V = np.array([timed.velocity_at(t) for t in ts])
            same_segment = rows[1:] == rows[:-1]
            acc = np.abs(np.diff(V, axis=0)) / np.diff(ts)[:, None]
            assert (acc[same_segment] <= a_max * (1 + 1e-6)).all()
            for r in (20, 40):  # at rest at the stop rows
                assert np.abs(timed.velocity_at(timed.times[r])).max() < 1e-6


def test_tool_speed_cap(panda, pick_plan):
    free = path_timing(pick_plan.joint_path, panda.v_max, None, 1.0)
    capped = path_timing(pick_plan.joint_path, panda.v_max, None, 1.0, robot=panda, tool_speed=0.1)
    assert capped.duration > free.duration
    ts, Q, _ = dense_speeds(capped, 2001)
    P = np.array([panda.fk(q)[:3, 3] for q in Q])
    tool_speed = np.linalg.norm(np.diff(P, axis=0), axis=1) / np.diff(ts)
    assert tool_speed.max() <= 0.1 * 1.03  # capped on the chord between rows; the arc is a little longer
    assert tool_speed.max() > 0.09


def test_time_law_rejects_bad_arguments(panda):
    with pytest.raises(ValueError, match="speed_scale"):
        time_parametrise(np.zeros((2, 7)), panda.v_max, speed_scale=0.0)
    with pytest.raises(ValueError, match="joint_path"):
        time_parametrise(np.zeros(7), panda.v_max)


# -- the simulated arm --------------------------------------------------------------------------------------

def test_simulated_arm_follows_the_path_in_time(panda, pick_plan):
    # The simulated arm executes the same Trajectory every backend gets (bt_lab.robot.timelaw).
    clock = SimulatedClock(100.0)
    sim = SimulatedRobot(panda, clock)
    path = pick_plan.joint_path[: pick_plan.segment_ends[0] + 1]
    sim.start(path)
    traj = trajectory(path, model="panda", speed_scale=0.3, robot=panda)
    np.testing.assert_allclose(sim.q(), path[0])
    rows = []
    for t in np.linspace(0.0, traj.duration, 41)[1:-1]:
        clock.advance_to(100.0 + t)
        status = sim.poll()
        assert status.running and 0 < status.progress < 1
        np.testing.assert_allclose(sim.q(), traj.q_at(t), atol=1e-12)
        rows.append(status.row)
    assert np.all(np.diff(rows) > 0)
    clock.advance_to(100.0 + traj.duration)
    status = sim.poll()
    assert status.done and status.progress == 1.0
    np.testing.assert_allclose(sim.q(), path[-1])
    clock.advance(5.0)
    np.testing.assert_allclose(sim.q(), path[-1])  # and stays there


def test_gripper_events_pause_the_arm_and_call_the_listener(panda, pick_plan):
    clock = SimulatedClock()
    sim = SimulatedRobot(panda, clock, gripper_time_s=0.8)
    heard = []
    sim.on_gripper(lambda action, q, t: heard.append((action, q, t)))
    sim.start(pick_plan)
    row = pick_plan.segment_ends[0]
    timed = trajectory(pick_plan, model="panda", speed_scale=0.3, robot=panda)
    t_row = timed.stops[0]
    clock.advance_to(t_row + 0.1)
    np.testing.assert_allclose(sim.q(), pick_plan.joint_path[row])
    assert 0.0 < sim.gripper_width() < 0.08  # closing
    assert heard == []
    clock.advance_to(t_row + 0.7)
    np.testing.assert_allclose(sim.q(), pick_plan.joint_path[row])  # still paused
    clock.advance_to(t_row + 0.81)
    assert np.abs(sim.q() - pick_plan.joint_path[row]).max() < 1e-3  # sets off again from the row, no jump
    clock.advance_to(t_row + 0.9)
    sim.poll()
    assert [h[0] for h in heard] == ["close"]
    np.testing.assert_allclose(heard[0][1], pick_plan.joint_path[row])
    assert heard[0][2] == pytest.approx(t_row + 0.8)
    assert sim.gripper_width() == 0.0
    assert not np.allclose(sim.q(), pick_plan.joint_path[row])  # moving on
    clock.advance_to(timed.duration + 1.6)
    assert sim.poll().done
    assert [h[0] for h in heard] == ["close", "open"]
    assert heard[1][2] == pytest.approx(timed.duration + 1.6)
    assert sim.gripper_width() == 0.08


def test_next_deadline_finishes_a_motion_in_a_few_jumps(panda, pick_plan):
    clock = SimulatedClock()
    sim = SimulatedRobot(panda, clock)
    sim.start(pick_plan)
    polls = 1
    while sim.poll().state is MotionState.RUNNING:
        clock.advance_to(sim.next_deadline())
        polls += 1
    # move, close, move, open: four deadlines, five polls.
    assert polls == 5
    assert sim.next_deadline() is None
    np.testing.assert_allclose(sim.q(), pick_plan.joint_path[-1])
    timed = trajectory(pick_plan, model="panda", speed_scale=0.3, robot=panda)
    assert clock.now() == pytest.approx(timed.duration + 2 * 0.8)


def test_stop_mid_motion_halts_at_the_interpolated_q(panda, pick_plan):
    clock = SimulatedClock()
    sim = SimulatedRobot(panda, clock)
    path = pick_plan.joint_path[: pick_plan.segment_ends[0] + 1]
    sim.start(path)
    clock.advance(0.5 * trajectory(path, robot=panda).duration)
    q_now = sim.q()
    sim.stop()
    status = sim.poll()
    assert status.failed and status.reason == "stopped"
    assert 0 < status.row < len(path) - 1 and status.row != int(status.row)
    np.testing.assert_allclose(sim.q(), q_now)
    clock.advance(10.0)
    np.testing.assert_allclose(sim.q(), q_now)  # holds
    assert sim.next_deadline() is None
    sim.stop()  # idempotent
    assert sim.poll() == status
    # A new motion starts from where the arm halted; a path from the old start is refused.
    with pytest.raises(RobotError, match="row 0"):
        sim.start(path)
    sim.start(np.array([q_now, q_now + 0.01]))
    clock.advance(5.0)
    assert sim.poll().done


def test_stop_when_idle_changes_nothing(panda):
    sim = SimulatedRobot(panda, SimulatedClock())
    sim.stop()
    assert sim.poll().state is MotionState.IDLE
    np.testing.assert_allclose(sim.q(), READY_Q)


def test_injected_protective_stop(panda, pick_plan):
    clock = SimulatedClock()
    sim = SimulatedRobot(panda, clock)
    sim.start(pick_plan)
    clock.advance(0.3)
    sim.inject_stop("robot-stop", auto_recover=False)  # a stop that needs the operator's recover()
    status = sim.poll()
    assert status.failed and status.reason == "robot-stop"
    q_held = sim.q()
    with pytest.raises(RobotError, match="protective stop"):
        sim.start(np.array([q_held]))
    sim.recover()
    sim.start(np.array([q_held, q_held + 0.01]))
    assert sim.poll().running


def test_a_reflex_recovers_automatically_and_the_arm_holds(panda, pick_plan):
    clock = SimulatedClock()
    sim = SimulatedRobot(panda, clock)
    sim.start(pick_plan)
    clock.advance(1.0)
    q_then = sim.q()
    sim.inject_stop("robot-stop")
    status = sim.poll()
    assert status.failed and status.reason == "robot-stop" and sim.recoveries == 1
    clock.advance(3.0)
    np.testing.assert_allclose(sim.q(), q_then)  # holds where the reflex stopped it
    sim.start(np.array([q_then, q_then + 0.01]))  # a new motion from here starts at once
    clock.advance(5.0)
    assert sim.poll().done


def test_move_gripper_alone(panda):
    clock = SimulatedClock()
    sim = SimulatedRobot(panda, clock, gripper_time_s=0.5)
    heard = []
    sim.on_gripper(lambda action, q, t: heard.append((action, t)))
    sim.move_gripper("close")
    assert sim.poll().running
    assert sim.next_deadline() == pytest.approx(0.5)
    clock.advance(0.25)
    assert sim.gripper_width() == pytest.approx(0.04)
    clock.advance(0.25)
    assert sim.poll().done and heard == [("close", 0.5)] and sim.gripper_width() == 0.0


def test_motion_listener_sees_each_poll(panda, pick_plan):
    clock = SimulatedClock()
    sim = SimulatedRobot(panda, clock)
    seen = []
    sim.on_motion(lambda q, t: seen.append(t))
    sim.start(pick_plan)
    for _ in range(3):
        clock.advance(0.1)
        sim.poll()
    assert seen == pytest.approx([0.1, 0.2, 0.3])


def test_bad_paths_are_refused(panda, pick_plan):
    clock = SimulatedClock()
    sim = SimulatedRobot(panda, clock)
    out = np.array([READY_Q, READY_Q])
    out[1, 3] = panda.q_max[3] + 0.01
    with pytest.raises(RobotError, match="row 1: panda_joint4 .* outside its limits"):
        sim.start(out)
    jump = np.array([READY_Q, READY_Q + [0, 0, 0.5, 0, 0, 0, 0]])
    with pytest.raises(RobotError, match="row 1: panda_joint3 jumps 0.500 rad"):
        sim.start(jump)
    with pytest.raises(RobotError, match="shape"):
        sim.start(np.zeros((3, 6)))
    nan = np.array([READY_Q, READY_Q])
    nan[1, 0] = np.nan
    with pytest.raises(RobotError, match="not a finite number"):
        sim.start(nan)
    with pytest.raises(RobotError, match="unknown gripper action 'squeeze'"):
        sim.start(pick_plan.joint_path, events=[(3, "squeeze")])
    with pytest.raises(RobotError, match="outside the path"):
        sim.start(pick_plan.joint_path, events=[(999, "close")])
    failed = type(pick_plan)(False, pick_plan.joint_path[:3], failure="joint_limit", message="joint 4 at its limit")
    with pytest.raises(RobotError, match="failed plan: joint 4 at its limit"):
        sim.start(failed)
    assert sim.poll().state is MotionState.IDLE  # nothing was started
    sim.start(pick_plan)
    with pytest.raises(RobotError, match="already moving"):
        sim.start(pick_plan)


def test_check_joint_path_accepts_a_planned_path(panda, pick_plan):
    checked = check_joint_path(panda, pick_plan.joint_path, READY_Q)
    assert checked.shape == pick_plan.joint_path.shape


def test_make_robot(panda, monkeypatch):
    clock = SimulatedClock()
    assert isinstance(make_robot("sim", panda, clock), SimulatedRobot)
    with pytest.raises(RobotError, match="unknown robot backend 'ur5'"):
        make_robot("ur5", panda, clock)
    with pytest.raises(RobotError, match="host"):
        make_robot("franky", panda, clock)
    monkeypatch.setitem(sys.modules, "franky", None)  # import franky now fails
    with pytest.raises(RobotError, match="pip install franky-control"):
        make_robot("franky", panda, clock, host="172.16.0.2")
    monkeypatch.setitem(sys.modules, "panda_py", None)
    with pytest.raises(RobotError, match="pip install panda-python"):
        make_robot("panda-python", panda, clock, host="172.16.0.2")


# -- franky, against a stand-in module ----------------------------------------------------------------------

def fake_franky_module(log):
    m = types.ModuleType("franky")

    class JointState:
        def __init__(self, position, velocity):
            self.position, self.velocity = list(position), list(velocity)

    class JointWaypoint:
        def __init__(self, target):
            self.target = target

    class JointWaypointMotion:
        def __init__(self, waypoints):
            self.waypoints = list(waypoints)

    class Future:
        def __init__(self, result=True):
            self.ready, self.result = False, result

        def wait(self, timeout=None):
            return self.ready

        def get(self):
            return self.result

    class Robot:
        def __init__(self, host):
            log.append(("Robot", host))
            self.relative_dynamics_factor = 1.0
            self.current_joint_state = JointState(READY_Q, np.zeros(7))
            self.finished = True
            self.error = None

        def move(self, motion, asynchronous=False):
            log.append(("move", motion, asynchronous))
            self.finished = False
            self.target = motion.waypoints[-1].target.position

        def join_motion(self, timeout=None):
            if self.error:
                raise RuntimeError(self.error)
            return self.finished

        def finish(self):  # the stand-in's way to let the motion end
            self.current_joint_state = JointState(self.target, np.zeros(7))
            self.finished = True

        def stop(self):
            log.append(("stop",))

        def recover_from_errors(self):
            log.append(("recover",))

    class Gripper:
        def __init__(self, host):
            self.width = 0.08
            self.futures = []

        def grasp_async(self, width, speed, force, epsilon_inner=0.005, epsilon_outer=0.005):
            log.append(("grasp_async", width, speed, force))
            self.futures.append(Future())
            return self.futures[-1]

        def open_async(self, speed):
            log.append(("open_async", speed))
            self.futures.append(Future())
            return self.futures[-1]

        def stop(self):
            log.append(("gripper.stop",))

    for cls in (JointState, JointWaypoint, JointWaypointMotion, Robot, Gripper):
        setattr(m, cls.__name__, cls)
    return m


def test_franky_adapter_runs_pieces_and_gripper_without_blocking(panda, pick_plan, monkeypatch):
    log = []
    monkeypatch.setitem(sys.modules, "franky", fake_franky_module(log))
    clock = SimulatedClock()
    arm = make_robot("franky", panda, clock, host="172.16.0.2", speed_scale=0.2)
    assert log[0] == ("Robot", "172.16.0.2") and arm._arm.relative_dynamics_factor == 0.2
    heard = []
    arm.on_gripper(lambda action, q, t: heard.append(action))
    arm.start(pick_plan)
    moves = [e for e in log if e[0] == "move"]
    assert len(moves) == 1 and moves[0][2] is True  # asynchronous
    waypoints = moves[0][1].waypoints
    row = pick_plan.segment_ends[0]
    np.testing.assert_allclose(waypoints[-1].target.position, pick_plan.joint_path[row])
    np.testing.assert_allclose(waypoints[-1].target.velocity, 0.0)
    assert any(np.abs(w.target.velocity).max() > 0 for w in waypoints[:-1])  # passes through, not stop-go
    assert arm.poll().running and arm.next_deadline() is not None
    arm._arm.finish()
    assert arm.poll().running
    assert log[-1][0] == "grasp_async"
    arm.poll()
    assert heard == []  # the gripper has not finished
    arm._hand.futures[-1].ready = True
    arm.poll()
    assert heard == ["close"]
    moves = [e for e in log if e[0] == "move"]
    assert len(moves) == 2
    np.testing.assert_allclose(moves[1][1].waypoints[-1].target.position, pick_plan.joint_path[-1])
    arm._arm.finish()
    arm.poll()
    assert log[-1][0] == "open_async"
    arm._hand.futures[-1].ready = True
    status = arm.poll()
    assert status.done and heard == ["close", "open"]
    np.testing.assert_allclose(arm.q(), pick_plan.joint_path[-1])


def test_franky_adapter_stop_and_errors(panda, pick_plan, monkeypatch):
    log = []
    monkeypatch.setitem(sys.modules, "franky", fake_franky_module(log))
    arm = FrankyRobot("172.16.0.2", panda, SimulatedClock())
    arm.start(pick_plan)
    with pytest.raises(RobotError, match="already moving"):
        arm.start(pick_plan)
    arm.stop()
    assert ("stop",) in log
    status = arm.poll()
    assert status.failed and status.reason == "stopped"
    arm.stop()
    assert log.count(("stop",)) == 1  # idempotent
    arm.start(pick_plan)
    arm._arm.error = "libfranka: Move command aborted: motion aborted by reflex! [cartesian_reflex]"
    status = arm.poll()
    assert status.failed and "cartesian_reflex" in status.reason
    arm.recover()
    assert ("recover",) in log


# -- panda-python, against a stand-in module ---------------------------------------------------------------

def fake_panda_py_module(log, tick_s=0.0005):
    m = types.ModuleType("panda_py")
    controllers = types.ModuleType("panda_py.controllers")
    libfranka = types.ModuleType("panda_py.libfranka")

    class JointPosition:  # panda-py 1
        def __init__(self):
            self.time = 0.0
            self.references = []

        def set_control(self, position, velocity):
            self.references.append((self.get_time(), np.array(position), np.array(velocity)))
            m.arm.q = np.array(position)  # a stand-in arm that tracks perfectly

        def get_time(self):  # the controller's own clock runs in real time from its start, as panda-py's
            if m.arm.controller is not self:
                return 0.0
            return time.monotonic() - m.arm.controller_started

    class Context:
        def __init__(self, arm, frequency, max_runtime):
            self.arm, self.dt, self.max_runtime, self.t = arm, 1.0 / frequency, max_runtime, 0.0

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False

        def ok(self):
            time.sleep(tick_s)
            self.t += self.dt
            self.arm.controller.time += self.dt
            return self.t <= self.max_runtime

    class Panda:
        def __init__(self, host):
            log.append(("Panda", host))
            self.q = READY_Q.copy()
            self.controller = None
            m.arm = self

        def start_controller(self, controller):
            log.append(("start_controller",))
            self.controller = controller
            self.controller_started = time.monotonic()

        def stop_controller(self):
            log.append(("stop_controller",))

        def create_context(self, frequency, max_runtime=0.0, max_iter=0):
            log.append(("create_context",))  # its ok() sleeps holding the GIL: the adapter must not use it
            return Context(self, frequency, max_runtime)

        def recover(self):
            log.append(("recover",))

    class GripperState:
        width = 0.08

    class Gripper:
        def __init__(self, host):
            log.append(("Gripper", host))

        def grasp(self, width, speed, force, epsilon_inner=0.005, epsilon_outer=0.005):
            log.append(("grasp", width, force, threading.current_thread().name))
            return True

        def move(self, width, speed):
            log.append(("gripper.move", width))
            return True

        def read_once(self):
            return GripperState()

        def stop(self):
            log.append(("gripper.stop",))
            return True

    controllers.JointPosition = JointPosition
    libfranka.Gripper = Gripper
    m.Panda, m.controllers, m.libfranka = Panda, controllers, libfranka
    return m


def wait_for(condition, limit_s=20.0):
    """Poll until ``condition()`` (a guard against hanging, not a timing assertion)."""
    deadline = time.monotonic() + limit_s
    while not condition():
        assert time.monotonic() < deadline, "the stand-in robot never got there"
        time.sleep(0.002)


def test_panda_python_adapter_steps_the_controller_along_the_time_law(panda, pick_plan, monkeypatch):
    log = []
    module = fake_panda_py_module(log, tick_s=0.0)
    monkeypatch.setitem(sys.modules, "panda_py", module)
    clock = SimulatedClock()
    arm = make_robot("panda-python", panda, clock, host="172.16.0.2", frequency_hz=500.0)
    heard = []
    arm.on_gripper(lambda action, q, t: heard.append((action, threading.current_thread() is threading.main_thread())))
    arm.start(pick_plan)
    wait_for(lambda: not arm.poll().running)
    status = arm.poll()
    assert status.done, status
    assert ("start_controller",) in log and log[-1] == ("stop_controller",)
    grasps = [e for e in log if e[0] == "grasp"]
    assert len(grasps) == 1 and grasps[0][3] != threading.main_thread().name  # the gripper ran in the worker
    assert ("gripper.move", 0.08) in log  # opened at the end
    assert heard == [("close", True), ("open", True)]  # listeners run in the polling thread
    refs = module.arm.controller.references
    traj = trajectory(pick_plan, model="panda", speed_scale=0.3, robot=panda)
    # It streams the motion's Trajectory: each reference is the trajectory's state at the controller's time
    # (position and velocity feedforward), and the trajectory itself passes the checker.
    for _t, _q, dq in refs[:: max(1, len(refs) // 40)]:
        assert (np.abs(dq) <= 0.3 * panda.v_max * (1 + 1e-6)).all()
    np.testing.assert_allclose(refs[-1][1], pick_plan.joint_path[-1])
    np.testing.assert_allclose(refs[-1][2], 0.0)
    ts, qs = traj.sample(1000)
    assert check(ts, qs, "panda", 0.3).worst <= 1.0
    assert len(refs) >= traj.duration * 500 * 0.5  # stepped near the asked frequency across the motion
    assert ("create_context",) not in log  # never paced by ctx.ok(), which sleeps holding the GIL


def test_panda_python_does_not_starve_the_ticking_thread(panda, pick_plan, monkeypatch):
    log = []
    module = fake_panda_py_module(log, tick_s=0.0)
    monkeypatch.setitem(sys.modules, "panda_py", module)
    arm = make_robot("panda-python", panda, SimulatedClock(), host="172.16.0.2", frequency_hz=1000.0)
    arm.start(pick_plan)
    ticks, t0 = 0, time.monotonic()
    while time.monotonic() - t0 < 0.3:  # a tick loop doing a little work each round
        arm.poll()
        ticks += 1
    refs = len(module.arm.controller.references)
    arm.stop()
    assert refs > 10 and ticks > 300, (refs, ticks)  # both threads made progress


def test_panda_python_settle_timeout_is_an_error(panda, monkeypatch):
    log = []
    module = fake_panda_py_module(log, tick_s=0.0)
    monkeypatch.setitem(sys.modules, "panda_py", module)
    arm = make_robot("panda-python", panda, SimulatedClock(), host="172.16.0.2", settle_time_s=0.1)
    stuck = READY_Q.copy()

    def set_control(position, velocity):  # an arm that cannot move (a blocked joint)
        module.arm.q = stuck.copy()

    orig = module.controllers.JointPosition

    class Blocked(orig):
        def set_control(self, position, velocity):
            set_control(position, velocity)

    module.controllers.JointPosition = Blocked
    path = np.array([READY_Q, READY_Q + 0.05])
    arm.start(path)
    wait_for(lambda: not arm.poll().running)
    status = arm.poll()
    assert status.failed and "did not settle" in status.reason and "rad off" in status.reason


def test_panda_python_adapter_stop(panda, pick_plan, monkeypatch):
    log = []
    module = fake_panda_py_module(log, tick_s=0.001)
    monkeypatch.setitem(sys.modules, "panda_py", module)
    arm = PandaPythonRobot("172.16.0.2", panda, SimulatedClock())
    arm.start(pick_plan)
    wait_for(lambda: module.arm.controller is not None and len(module.arm.controller.references) > 20)
    assert arm.poll().running
    arm.stop()
    status = arm.poll()
    assert status.failed and status.reason == "stopped"
    assert ("stop_controller",) in log
    assert not any(e[0] == "grasp" for e in log)  # halted before the gripper event
    n = len(module.arm.controller.references)
    time.sleep(0.05)
    assert len(module.arm.controller.references) <= n + 1  # the worker has let go of the arm
    assert not np.allclose(arm.q(), pick_plan.joint_path[-1])
    arm.stop()
    assert log.count(("stop_controller",)) == 1


def test_the_backend_table_is_the_lab_files_vocabulary_and_every_row_is_a_backend():
    """One row per ``robot.backend`` a lab file may name, each an implementation of the one interface."""
    from bt_lab.config.lab import ROBOT_BACKENDS
    from bt_lab.robot.backends import BACKENDS
    from bt_lab.robot.backends.base import RobotBackend

    assert tuple(BACKENDS) == ROBOT_BACKENDS
    for name, cls in BACKENDS.items():
        assert issubclass(cls, RobotBackend), name
        assert not getattr(cls, "__abstractmethods__", None), f"{name}: {cls.__abstractmethods__}"


def test_a_backend_that_leaves_out_part_of_the_interface_cannot_be_made():
    from bt_lab.robot.backends.base import RobotBackend

    class Half(RobotBackend):
        def q(self):
            return np.zeros(7)

    with pytest.raises(TypeError, match="abstract"):
        Half()


def test_backends_and_the_time_law_take_a_motion_apart_in_one_place(panda, pick_plan):
    """The trajectory and the arm refuse the same bad event with the same words (one function)."""
    clock = SimulatedClock()
    sim = SimulatedRobot(panda, clock)
    for events in ([(3, "squeeze")], [(999, "close")], [("x", "close")]):
        with pytest.raises(Exception) as by_law:
            trajectory(pick_plan.joint_path, events=events, robot=panda)
        with pytest.raises(RobotError) as by_arm:
            sim.start(pick_plan.joint_path, events=events)
        assert str(by_law.value) == str(by_arm.value)
    failed = type(pick_plan)(False, pick_plan.joint_path[:3], failure="joint_limit", message="")
    with pytest.raises(RobotError, match="failed plan: joint_limit"):
        sim.start(failed)
