"""The real bench: the drivers for the devices a ``real`` lab file names.

The same ``Bench`` as the simulated lab, with the real drivers behind it: the Arduino on its serial port
(valves and relays), one ``Dispenser`` per reagent on it, Vernier Go Direct probes, an OpenCV or
RealSense camera, and the arm through panda-python or franky. Nothing here can run on this machine
without the hardware; a missing vendor package or device gives a clear error naming it, and whatever
was opened before the failure is closed again (made safe first).
"""

from __future__ import annotations

from bt_lab.drivers.bench import Bench, RelaySwitch

__all__ = ["real_bench"]


def real_bench(lab, clock) -> Bench:
    from bt_lab.drivers.arduino import Arduino
    from bt_lab.drivers.dispenser import Dispenser
    from bt_lab.robot import Panda, make_robot

    bench = Bench(lab=lab, clock=clock, robot=None)
    try:
        bench.robot = make_robot(lab.robot.backend, Panda(tcp=lab.robot.tcp), clock, host=lab.robot.host)
        bench.on_close(bench.robot.close)
        arduino = Arduino(lab.arduino.port, lab.arduino.baud, watchdog_s=lab.arduino.watchdog_s,
                          boot_wait_s=lab.arduino.boot_wait_s)
        bench.arduino = arduino
        bench.on_close(arduino.close)
        for reagent, d in lab.dispensers.items():
            bench.dispensers[reagent] = Dispenser(arduino, d.valve, d.calibration, d.reservoir.volume_ml,
                                                  clock=clock, name=reagent)
        for name, relay in lab.relays.items():
            bench.relays[name] = RelaySwitch(name, relay.channel, arduino)
        for name, p in lab.probes.items():
            bench.probes[name] = _probe(p, clock)
            bench.on_close(bench.probes[name].close)
        if lab.camera is not None:
            bench.camera = _camera(lab.camera)
            close = getattr(bench.camera, "close", None)
            if close is not None:
                bench.on_close(close)
        bench.vials = {name: tuple(v.click) for name, v in lab.vials.items()}
    except Exception:
        bench.close()
        raise
    return bench


def _probe(p, clock):
    from bt_lab.drivers.probes import GoDirectPhProbe, GoDirectTemperatureProbe

    if p.driver != "godirect":
        raise ValueError(f"probe {p.name}: driver {p.driver!r} is not a real driver (a real lab uses godirect)")
    cls = GoDirectPhProbe if p.kind == "ph" else GoDirectTemperatureProbe
    probe = cls(device=p.device, clock=clock, name=p.name)
    probe.open()
    return probe


def _camera(c):
    from bt_lab.drivers.camera import OpenCVCamera, RealSenseCamera

    held = dict(warmup_frames=c.warmup_frames, exposure=c.exposure, white_balance=c.white_balance,
                brightness_drift=c.brightness_drift)
    if c.driver == "realsense":
        return RealSenseCamera(width=c.width, height=c.height, serial=c.serial, **held)
    if c.driver == "opencv":
        return OpenCVCamera(device=c.device, width=c.width, height=c.height, **held)
    raise ValueError(f"camera {c.name}: driver {c.driver!r} is not a real driver (opencv or realsense)")
