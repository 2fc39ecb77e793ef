"""How long a request blocks its caller (a leaf, in the runner's tick) when the Arduino's port was lost.

A classic Uno resets when its port is reopened and runs its bootloader for ``--reset`` s; the driver
waits ``--boot-wait`` s after an opening. The emulator plays such a board on a pty, is unplugged and
plugged back in, and then a request is made every 10 ms as a ticking runner would. Prints the longest
time one request held its caller, how many were refused (``ArduinoBooting``) and when the first one
succeeded after the replug.

    python benchmarks/arduino_reconnect.py [--reset 1.2] [--boot-wait 1.5]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from bt_lab.drivers.arduino import Arduino, ArduinoError
from bt_lab.sim.arduino import ArduinoEmulator


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reset", type=float, default=1.2, help="the bootloader's time (s)")
    parser.add_argument("--boot-wait", type=float, default=1.5, help="the driver's boot_wait_s")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        link = Path(folder) / "ttyBTLAB"
        emu = ArduinoEmulator(watchdog_s=2.0, link=link, reset_on_open_s=args.reset)
        emu.start()
        t0 = time.monotonic()
        board = Arduino(str(link), timeout_s=0.5, retries=2, heartbeat=False, boot_wait_s=args.boot_wait)
        print(f"first connect (bench open): {time.monotonic() - t0:.3f} s")
        try:
            board.set_relay(0, True)
            emu.stop()
            emu.start()
            replugged = time.monotonic()
            longest, refused, errors = 0.0, 0, []
            while True:
                t = time.monotonic()
                try:
                    board.status()
                    ok = True
                except ArduinoError as exc:
                    ok = False
                    refused += 1
                    errors.append(type(exc).__name__)
                longest = max(longest, time.monotonic() - t)
                if ok:
                    break
                time.sleep(0.01)
            print(f"after the replug: longest single request {longest * 1e3:.1f} ms, {refused} refused "
                  f"({', '.join(sorted(set(errors))) or 'none'}), first success after "
                  f"{time.monotonic() - replugged:.3f} s, reconnects {board.reconnects}, opens {board.opens}")
        finally:
            board.close()
            emu.stop()


if __name__ == "__main__":
    main()
