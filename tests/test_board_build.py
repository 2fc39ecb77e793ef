"""The sketch compiled for a real board (arduino:avr:uno) with Debian's Arduino packages, through
devices/arduino/build.sh. Skipped where the toolchain is not installed (.ci/run installs it)."""

import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BUILD = ROOT / "devices" / "arduino" / "build.sh"
SKETCH = ROOT / "devices" / "arduino" / "bt_lab_io"

needs_toolchain = pytest.mark.skipif(
    not all(shutil.which(t) for t in ("arduino-builder", "avr-gcc", "avr-size", "avr-objdump")),
    reason="needs Debian's gcc-avr avr-libc arduino-core-avr arduino-builder (.ci/run installs them)")


def build(*args, env=None):
    return subprocess.run(["bash", str(BUILD), *args], capture_output=True, text=True, timeout=600,
                          env={**os.environ, **(env or {})})


@needs_toolchain
def test_the_sketch_builds_for_the_uno_and_reports_flash_and_ram(tmp_path):
    r = build("--out", str(tmp_path))
    assert r.returncode == 0, r.stdout + r.stderr
    m = re.search(r"bt_lab_io for arduino:avr:uno: flash (\d+) B of 32256 B, RAM (\d+) B of 2048 B", r.stdout)
    assert m, r.stdout
    flash, ram = int(m.group(1)), int(m.group(2))
    elf = tmp_path / "bt_lab_io.ino.elf"
    sizes = subprocess.run(["avr-size", str(elf)], capture_output=True, text=True, check=True).stdout
    text, data, bss = (int(x) for x in sizes.splitlines()[1].split()[:3])
    assert (flash, ram) == (text + data, data + bss)
    assert 4000 < flash < 32256 and 500 < ram < 2048 - 512  # room left for the stack
    hex_lines = (tmp_path / "bt_lab_io.ino.hex").read_text().split()
    assert hex_lines[0].startswith(":") and hex_lines[-1] == ":00000001FF"  # Intel HEX, for avrdude
    assert not list(SKETCH.glob("*.hex")) and not (SKETCH / "build").exists()  # nothing built in the repo


@needs_toolchain
def test_the_avr_build_feeds_the_hardware_watchdog(tmp_path):
    r = build("--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    elf = str(tmp_path / "bt_lab_io.ino.elf")
    disassembly = subprocess.run(["avr-objdump", "-d", elf], capture_output=True, text=True, check=True).stdout
    functions = dict(re.findall(r"\n[0-9a-f]+ <([^>]+)>:\n(.*?)(?=\n\n)", disassembly, re.S))
    off = next(body for name, body in functions.items() if "btio_wdt_off" in name)
    # after a reset, first thing (.init3): MCUSR cleared (out 0x34), the watchdog disabled (wdr, WDTCSR)
    assert "out\t0x34, r1" in off and "wdr" in off and "0x0060" in off
    # setup() and loop() are inlined into main(): wdt_enable writes WDTCSR; loop() feeds it every round
    main = functions["main"]
    assert main.count("wdr") >= 2 and "sts\t0x0060" in main


@needs_toolchain
def test_a_warning_in_bt_labs_files_fails_the_build(tmp_path):
    sketch = tmp_path / "bt_lab_io"
    shutil.copytree(SKETCH, sketch)
    ino = sketch / "bt_lab_io.ino"
    ino.write_text(ino.read_text().replace("void loop() {", "void loop() {\n  int unused_here = 3;", 1))
    r = build("--sketch", str(sketch), "--out", str(tmp_path / "out"))
    assert r.returncode == 1
    assert "bt_lab_io.ino" in r.stderr and "unused variable" in r.stderr
    assert "1 warning(s) in bt-lab's files" in r.stderr
    assert not (tmp_path / "out" / "bt_lab_io.ino.hex").exists()


def test_a_missing_toolchain_is_named_with_the_packages_to_install(tmp_path):
    r = build("--out", str(tmp_path), env={"BT_LAB_ARDUINO_BUILDER_SHARE": str(tmp_path / "none")})
    assert r.returncode == 2
    assert "apt-get install gcc-avr avr-libc arduino-core-avr arduino-builder" in r.stderr
    r = build("--frobnicate")
    assert r.returncode == 2 and "unknown argument" in r.stderr
