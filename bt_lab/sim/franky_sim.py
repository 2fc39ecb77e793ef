"""franky-sim with a command log and a reflex to inject: ``python -m bt_lab.sim.franky_sim``.

The same server as ``franky-sim -s mujoco --hostname 127.0.0.1`` (franky-sim's ``MujocoSimulator`` and
``SimulationServer``: a MuJoCo FR3 that speaks the libfranka network protocol), with two additions for
tests and for checking what a real arm would be sent:

- ``--log FILE`` records every joint-position command the client sent during a motion (``q_c`` of each
  libfranka UDP command, which franky-sim's robot model then follows in ``joint_position_control``),
  timed by libfranka's message id (one per 1 ms robot tick), with the motion's id. Written as ``.npz``
  (``t`` (N,) s, ``q`` (N, 7) rad, ``motion`` (N,)) when the server stops (SIGINT or SIGTERM). A tick
  whose command came late has no row (``t`` then skips 1 ms).
- ``--reflex-move N --reflex-at S`` aborts the N-th motion (1-based, counting libfranka Move commands)
  ``S`` seconds after it started, as a reflex does on a real arm: the arm holds the last commanded
  joints, the motion ends with libfranka's "reflex aborted" status and the robot reports a
  ``joint_reflex`` error (robot mode Reflex) until the client runs the automatic error recovery.

franky-sim's own code is not changed: the additions wrap its robot's ``joint_position_control``, register a
post-step callback and extend the robot server's state, all from outside.
"""

from __future__ import annotations

import argparse
import dataclasses
import signal
import sys
from typing import Any

import numpy as np

__all__ = ["main"]

#: libfranka's error list position of ``joint_reflex`` (franka::Errors, as franky-sim packs 41 flags).
JOINT_REFLEX = 6


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bt_lab.sim.franky_sim", description=__doc__.splitlines()[0])
    parser.add_argument("--hostname", default="127.0.0.1")
    parser.add_argument("--log", help="write the commanded joints at 1 kHz to this .npz file on exit")
    parser.add_argument("--reflex-move", type=int, default=0, help="abort this motion (1-based) with a reflex")
    parser.add_argument("--reflex-at", type=float, default=0.5, help="seconds into that motion")
    args = parser.parse_args(argv)

    try:
        import franky_sim
        from franky_sim.franka_robot_protocol import (
            AutomaticErrorRecoveryCommand,
            MoveStatus,
            RobotCommand,
            RobotMode,
            UDPCommand,
        )
        from franky_sim.franka_server import BaseCommand
        from franky_sim.mujoco_simulator import MujocoSimulator
    except ImportError as exc:
        print(f"franky-sim with MuJoCo is not installed ({exc}): pip install 'bt-lab[franka-sim]'", file=sys.stderr)
        return 2

    log_t: list[float] = []
    log_q: list[np.ndarray] = []
    log_motion: list[int] = []
    state = {"step": 0, "moves": 0, "motion": 0, "motion_start_step": 0, "fault": False, "fired": False}

    with MujocoSimulator(enable_visualization=False) as sim:
        robot = sim.add_robot()
        with franky_sim.SimulationServer(sim, hostname_candidates=[args.hostname]) as server:
            rs = server.robot_servers[0]
            cls: Any = type(rs)  # the server class franky-sim made, subclassed here (franky-sim is untyped)

            class FaultyServer(cls):  # the robot server, logging commands and reporting the injected error
                def _handle_udp_command(self, command_data: bytes):
                    cmd = UDPCommand.from_bytes(command_data)
                    motion = self.current_motion_id
                    if args.log and motion and cmd.message_id > 0 and not cmd.motion_generation_finished:
                        log_t.append(cmd.message_id * 0.001)
                        log_q.append(np.array(cmd.q_c, dtype=float))
                        log_motion.append(int(motion))
                    return cls._handle_udp_command(self, command_data)

                @property
                def robot_state(self):
                    s = cls.robot_state.fget(self)
                    if not state["fault"]:
                        return s
                    errors = tuple(i == JOINT_REFLEX for i in range(len(s.errors)))
                    return dataclasses.replace(s, robot_mode=RobotMode.kReflex, errors=errors,
                                               current_errors=errors, last_motion_errors=errors,
                                               reflex_reason=errors)

            rs.__class__ = FaultyServer
            recovery = AutomaticErrorRecoveryCommand.handle

            def recover(self, srv):
                state["fault"] = False
                return recovery(self, srv)

            AutomaticErrorRecoveryCommand.handle = recover

            def after_step(_sim):
                state["step"] += 1
                motion = rs.current_motion_id
                if motion and motion != state["motion"]:
                    state["motion"], state["moves"] = motion, state["moves"] + 1
                    state["motion_start_step"] = state["step"]
                elif not motion:
                    state["motion"] = 0
                if (args.reflex_move and not state["fired"] and motion and state["moves"] == args.reflex_move
                        and (state["step"] - state["motion_start_step"]) * 0.001 >= args.reflex_at):
                    state["fired"], state["fault"], state["abort"] = True, True, motion
                    rs.stop_motion(send_preemption_signal=False)  # hold the last commanded joints
                    rs.reset_current_motion_id()
                    print(f"reflex injected in motion {state['moves']} at {state['step'] * 0.001:.3f} s", flush=True)
                elif state.get("abort"):  # a tick later, when the client has the error in its state
                    BaseCommand.send_response(rs._tcp_socket, RobotCommand.kMove, state.pop("abort"),
                                              MoveStatus.kReflexAborted)

            sim.register_post_step_callback(after_step)

            def finish(*_):
                server.running = False

            signal.signal(signal.SIGTERM, finish)
            print(f"Connect to the server using '{robot.hostname}' as the robot IP address", flush=True)
            try:
                server.run_forever()
            except KeyboardInterrupt:
                pass
            finally:
                if args.log:
                    np.savez(args.log, t=np.array(log_t), q=np.array(log_q).reshape(-1, 7),
                             motion=np.array(log_motion, dtype=int))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
