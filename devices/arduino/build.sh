#!/usr/bin/env bash
# Builds the bt_lab_io sketch for a real board with Debian's Arduino packages:
#   apt-get install gcc-avr avr-libc arduino-core-avr arduino-builder
#
#   devices/arduino/build.sh [--fqbn arduino:avr:uno] [--sketch DIR] [--out DIR]
#
# - Prints the flash and RAM the sketch uses.
# - Fails (exit 1) on any compiler warning in bt-lab's own files (the sketch folder); the Arduino
#   core's warnings are the core's and are not counted.
# - Leaves bt_lab_io.ino.hex (for avrdude) and bt_lab_io.ino.elf in --out (default: a cache folder,
#   never this repository). docs/firmware.md says how to upload it.
#
# Debian's arduino-builder 1.3.25 with arduino-core-avr 1.8.x needs two workarounds:
# 1. its platform.txt (ctags, the preprocessor recipe) lives in /usr/share/arduino-builder/, but the
#    builder reads it only from the root of a hardware folder ("ctags pattern is missing"), so the
#    build uses a hardware folder of its own: that platform.txt plus a link to the Debian core;
# 2. WString.cpp uses DECIMAL_DIG, which Debian's avr-libc does not define, so it is passed as
#    -DDECIMAL_DIG=17 (the value for a 64-bit double; the core uses it only to size a buffer).
set -euo pipefail

here="$(cd "$(dirname "$0")" && pwd)"
fqbn="arduino:avr:uno"
sketch="$here/bt_lab_io"
out="${XDG_CACHE_HOME:-${HOME:-/tmp}/.cache}/bt-lab/board-build"
core="${BT_LAB_ARDUINO_HARDWARE:-/usr/share/arduino/hardware}"
builder_share="${BT_LAB_ARDUINO_BUILDER_SHARE:-/usr/share/arduino-builder}"

usage() { sed -n '2,11p' "$0" | sed 's/^# \{0,1\}//'; }
while [ $# -gt 0 ]; do
    case "$1" in
        --fqbn) fqbn="$2"; shift 2 ;;
        --sketch) sketch="$(cd "$2" && pwd)"; shift 2 ;;
        --out) out="$2"; shift 2 ;;
        -h|--help) usage; exit 0 ;;
        *) echo "build.sh: unknown argument '$1'" >&2; usage >&2; exit 2 ;;
    esac
done

missing=()
for tool in arduino-builder avr-gcc avr-size; do
    command -v "$tool" >/dev/null 2>&1 || missing+=("$tool")
done
[ -f "$builder_share/platform.txt" ] || missing+=("$builder_share/platform.txt")
[ -d "$core/arduino/avr" ] || missing+=("$core/arduino/avr")
if [ ${#missing[@]} -gt 0 ]; then
    echo "build.sh: missing ${missing[*]}" >&2
    echo "  install: sudo apt-get install gcc-avr avr-libc arduino-core-avr arduino-builder" >&2
    exit 2
fi
name="$(basename "$sketch")"
if [ ! -f "$sketch/$name.ino" ]; then
    echo "build.sh: $sketch has no $name.ino (a sketch folder holds <folder name>.ino)" >&2
    exit 2
fi

work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
mkdir -p "$work/hardware" "$work/build" "$out"
cp "$builder_share/platform.txt" "$work/hardware/platform.txt"   # workaround 1
ln -s "$core/arduino" "$work/hardware/arduino"

log="$work/build.log"
status=0
arduino-builder -compile -logger human -warnings all \
    -hardware "$work/hardware" -tools /usr/bin -fqbn "$fqbn" \
    -build-path "$work/build" \
    -prefs "compiler.cpp.extra_flags=-DDECIMAL_DIG=17" \
    "$sketch/$name.ino" >"$log" 2>&1 || status=$?                 # workaround 2 above
if [ "$status" -ne 0 ]; then
    cat "$log" >&2
    echo "build.sh: arduino-builder failed (exit $status) for $fqbn" >&2
    exit 1
fi

# Our files: the sketch folder, as compiled from the copy under build/sketch/ or from itself.
ours="$(grep -E "(/sketch/|$sketch/)[^: ]+:[0-9]+(:[0-9]+)?: warning:" "$log" || true)"
if [ -n "$ours" ]; then
    echo "$ours" >&2
    echo "build.sh: $(printf '%s\n' "$ours" | wc -l) warning(s) in bt-lab's files: fix them" >&2
    exit 1
fi

elf="$work/build/$name.ino.elf"
hex="$work/build/$name.ino.hex"
cp "$elf" "$hex" "$out/"
# avr-size: text + data is what goes to flash; data + bss is the RAM the globals take.
read -r text data bss _ < <(avr-size "$elf" | awk 'NR == 2 {print $1, $2, $3}')
flash=$((text + data))
ram=$((data + bss))
max_flash="$(grep -E '^Sketch uses' "$log" | sed -E 's/.*Maximum is ([0-9]+) bytes.*/\1/' || true)"
max_ram="$(grep -E '^Global variables use' "$log" | sed -E 's/.*Maximum is ([0-9]+) bytes.*/\1/' || true)"
echo "bt_lab_io for $fqbn: flash $flash B${max_flash:+ of $max_flash B}, RAM $ram B${max_ram:+ of $max_ram B} (globals)"
echo "hex: $out/$name.ino.hex"
