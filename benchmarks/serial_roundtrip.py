"""Round-trip latency of the Arduino driver against the emulator on a pty.

Prints, for each emulator core (compiled firmware code, Python port), the median and
99th-percentile wall time of PING, STATUS and VALVE requests through real pyserial.

    python benchmarks/serial_roundtrip.py [--n 2000]
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import time

from bt_lab.drivers.arduino import Arduino
from bt_lab.sim.arduino import ArduinoEmulator


def measure(core: str, n: int) -> None:
    emulator = ArduinoEmulator(core=core)
    emulator.start()
    try:
        with Arduino(emulator.path, heartbeat=False) as arduino:
            requests = {
                "PING": arduino.ping,
                "STATUS": arduino.status,
                "VALVE": lambda: arduino.open_valve(0, 5),
            }
            for name, call in requests.items():
                samples = []
                for _ in range(n):
                    t = time.perf_counter()
                    call()
                    samples.append(time.perf_counter() - t)
                samples.sort()
                median = statistics.median(samples) * 1e3
                p99 = samples[int(0.99 * (len(samples) - 1))] * 1e3
                print(f"{core:9s} {name:7s} n={n:5d}  median {median:6.3f} ms  p99 {p99:6.3f} ms")
    finally:
        emulator.stop()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=2000, help="requests per kind")
    args = parser.parse_args()
    cores = ["compiled", "python"] if shutil.which("g++") else ["python"]
    for core in cores:
        measure(core, args.n)


if __name__ == "__main__":
    main()
