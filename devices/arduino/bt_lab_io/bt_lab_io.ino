// bt_lab_io: bt-lab's valve and relay controller.
// Board: Arduino UNO R4 WiFi (or Minima), or a classic Arduino Uno (ATmega328P,
// fqbn arduino:avr:uno; build with devices/arduino/build.sh), with an L293D
// motor shield (the Adafruit Motor Shield v1 layout and its clones).
//
// The protocol, the parser and the valve/relay/watchdog logic live in
// btio_protocol.* and btio_device.*, plain C++ that the host tests and the
// Python emulator compile too.  This file only moves bytes and drives pins.
//
// How the shield is driven
// ------------------------
// The two L293D chips take their inputs from a 74HC595 shift register:
//   D8  DIR_SER   serial data      D4  DIR_CLK   shift clock
//   D12 DIR_LATCH storage latch    D7  DIR_EN    output enable (active LOW)
// and each bridge pair has an enable line: M1 D11, M2 D3, M3 D6, M4 D5.
// We hold all four enables HIGH, so every L293D output simply follows its
// 74HC595 bit: bit set = output at the motor supply, clear = output at ground.
// Each load (a 12 V solenoid valve, a relay coil) goes from one output to
// ground, so the 8 outputs are 8 independent switches.  The L293D's own clamp
// diodes take the coils' turn-off spikes; keep each load under 600 mA.
//
//   channel   output  74HC595 bit      channel   output  74HC595 bit
//   valve 0   M1 A    2                valve 4   M3 A    5
//   valve 1   M1 B    3                valve 5   M3 B    7
//   valve 2   M2 A    1                relay 0   M4 A    0   (heater)
//   valve 3   M2 B    4                relay 1   M4 B    6   (stir plate)
//
// Start-up order matters: the 74HC595 powers up with random bits, so setup()
// shifts out zeros before it pulls DIR_EN low.  Nothing is ever on until the
// host asks, and everything goes off after watchdog_ms of host silence.

#include "btio_device.h"

#if defined(ARDUINO_UNOR4_WIFI) || defined(ARDUINO_UNOR4_MINIMA)
#include <WDT.h>
#define BTIO_HAVE_HW_WDT 1
#elif defined(ARDUINO_ARCH_AVR)
#include <avr/wdt.h>
#define BTIO_HAVE_AVR_WDT 1
// After a watchdog reset the watchdog stays enabled (at its shortest period) until
// it is turned off, so it is turned off before anything else runs (avr-libc's
// recipe: a function in .init3, ahead of the C++ constructors).
void btio_wdt_off(void) __attribute__((naked, used, section(".init3")));
void btio_wdt_off(void) {
  MCUSR = 0;  // WDRF set keeps the watchdog on
  wdt_disable();
}
#endif

static const uint8_t PIN_DIR_SER = 8;
static const uint8_t PIN_DIR_CLK = 4;
static const uint8_t PIN_DIR_LATCH = 12;
static const uint8_t PIN_DIR_EN = 7;
static const uint8_t PIN_BRIDGE_EN[4] = {11, 3, 6, 5};

static const uint8_t N_VALVES = 6;
static const uint8_t N_RELAYS = 2;
static const uint8_t VALVE_BIT[N_VALVES] = {2, 3, 1, 4, 5, 7};
static const uint8_t RELAY_BIT[N_RELAYS] = {0, 6};

static const uint16_t VALVE_CAP_MS = 10000;   // longest single opening
static const uint16_t WATCHDOG_MS = 2000;     // host silence before all off
static const uint32_t BAUD = 115200;

static btio_device dev;
static char reply[BTIO_REPLY_MAX];
static uint8_t shown_valves = 0xFF;  // forces the first write
static uint8_t shown_relays = 0xFF;

static void write_shift_register(uint8_t bits) {
  digitalWrite(PIN_DIR_LATCH, LOW);
  shiftOut(PIN_DIR_SER, PIN_DIR_CLK, MSBFIRST, bits);
  digitalWrite(PIN_DIR_LATCH, HIGH);  // outputs change together on this edge
}

static void show_outputs() {
  uint8_t valves = btio_device_valves(&dev);
  uint8_t relays = btio_device_relays(&dev);
  if (valves == shown_valves && relays == shown_relays) return;
  uint8_t bits = 0;
  for (uint8_t c = 0; c < N_VALVES; ++c)
    if (valves >> c & 1) bits |= (uint8_t)(1 << VALVE_BIT[c]);
  for (uint8_t c = 0; c < N_RELAYS; ++c)
    if (relays >> c & 1) bits |= (uint8_t)(1 << RELAY_BIT[c]);
  write_shift_register(bits);
  shown_valves = valves;
  shown_relays = relays;
}

void setup() {
  pinMode(PIN_DIR_SER, OUTPUT);
  pinMode(PIN_DIR_CLK, OUTPUT);
  pinMode(PIN_DIR_LATCH, OUTPUT);
  digitalWrite(PIN_DIR_EN, HIGH);  // outputs disabled while the register is random
  pinMode(PIN_DIR_EN, OUTPUT);
  write_shift_register(0);
  digitalWrite(PIN_DIR_EN, LOW);
  for (uint8_t i = 0; i < 4; ++i) {
    pinMode(PIN_BRIDGE_EN[i], OUTPUT);
    digitalWrite(PIN_BRIDGE_EN[i], HIGH);
  }

  btio_device_init(&dev, N_VALVES, N_RELAYS, VALVE_CAP_MS, WATCHDOG_MS);
  show_outputs();
  Serial.begin(BAUD);
#ifdef BTIO_HAVE_HW_WDT
  // If loop() ever hangs, the MCU resets and setup() turns everything off.
  WDT.begin(1000);
#endif
#ifdef BTIO_HAVE_AVR_WDT
  wdt_enable(WDTO_1S);  // the same on AVR: a reset after 1 s without wdt_reset()
#endif
}

void loop() {
  // Drain what has arrived, but yield to the tick below at least every 64 bytes.
  for (uint8_t n = 0; n < 64 && Serial.available() > 0; ++n) {
    uint32_t now = millis();
    size_t len = btio_device_feed(&dev, (uint8_t)Serial.read(), now, now, reply, sizeof reply);
    show_outputs();  // open or close before acknowledging
    if (len) Serial.write(reply, len);
  }
  uint32_t now = millis();
  btio_device_tick(&dev, now, now);
  show_outputs();
#ifdef BTIO_HAVE_HW_WDT
  WDT.refresh();
#endif
#ifdef BTIO_HAVE_AVR_WDT
  wdt_reset();
#endif
}
