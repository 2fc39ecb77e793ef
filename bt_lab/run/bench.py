"""The real bench: the drivers for the devices a ``real`` lab file names.

The same ``Bench`` as the simulated lab, with the real drivers behind it: the Arduino on its serial port
(valves and relays), one ``Dispenser`` per reagent on it, Vernier Go Direct probes, an OpenCV or
RealSense camera, and the arm through panda-python or franky. Nothing here can run on this machine
without the hardware; a missing vendor package or device gives a clear error naming it, and whatever
was opened before the failure is closed again (made safe first).
"""

from __future__ import annotations

from bt_lab.drivers.bench import Bench, RelaySwitch

__all__ = ["real_bench", "check_channels"]


def real_bench(lab, clock) -> Bench:
    from bt_lab.drivers.arduino import Arduino
    from bt_lab.drivers.dispenser import Dispenser
    from bt_lab.robot import Panda, make_robot

    bench = Bench(lab=lab, clock=clock, robot=None)
    try:
        options = {"model": lab.robot.model}
        if lab.robot.backend == "franky":
            options["realtime"] = lab.robot.realtime
        bench.robot = make_robot(lab.robot.backend, Panda(tcp=lab.robot.tcp), clock, host=lab.robot.host,
                                 **options)
        bench.on_close(bench.robot.close)
        arduino = Arduino(lab.arduino.port, lab.arduino.baud, watchdog_s=lab.arduino.watchdog_s,
                          boot_wait_s=lab.arduino.boot_wait_s)
        bench.arduino = arduino
        bench.on_close(arduino.close)
        check_channels(lab, arduino.n_valves, arduino.n_relays)  # now, not at the first dose hours in
        for reagent, d in lab.dispensers.items():
            bench.dispensers[reagent] = Dispenser(arduino, d.valve, d.calibration, d.reservoir.volume_ml,
                                                  clock=clock, name=reagent)
        for name, relay in lab.relays.items():
            bench.relays[name] = RelaySwitch(name, relay.channel, arduino)
        for name, p in lab.probes.items():
            probe = _probe(p, clock)
            bench.probes[name] = probe
            bench.on_close(probe.close)
        if lab.camera is not None:
            bench.camera = _camera(lab.camera)
            close = getattr(bench.camera, "close", None)
            if close is not None:
                bench.on_close(close)
        bench.vials = {name: tuple(v.click) for name, v in lab.vials.items()}
    except BaseException:  # Ctrl-C during a BLE scan included: what was opened is made safe and closed
        bench.close()
        raise
    return bench


def check_channels(lab, n_valves: int, n_relays: int) -> None:
    """Raises ``ValueError`` naming each dispenser valve and relay channel of ``lab`` that the board
    (``n_valves`` valves, ``n_relays`` relays, from its STATUS) does not have."""
    missing = [f"dispenser '{name}' valve {d.valve}" for name, d in lab.dispensers.items() if d.valve >= n_valves]
    missing += [f"relay '{name}' channel {r.channel}" for name, r in lab.relays.items() if r.channel >= n_relays]
    if missing:
        def count(n, what):
            return f"{n} {what}" + (f" (0-{n - 1})" if n else "")

        raise ValueError(f"the lab uses {', '.join(missing)}, but the board has {count(n_valves, 'valves')} "
                         f"and {count(n_relays, 'relays')}; fix the lab file ({lab.path}) or the board")


def _probe(p, clock):
    from bt_lab.drivers.probes import make_probe

    probe = make_probe(p, clock)
    probe.open()
    return probe


def _camera(c):
    from bt_lab.drivers.cameras import make_camera

    return make_camera(c)
