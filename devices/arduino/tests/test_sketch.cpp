// Runs bt_lab_io.ino on the host against arduino_stub/Arduino.h and checks what reaches
// the 74HC595: start-up order, the channel-to-bit map, valve timing and the watchdog.
// Build (from devices/arduino/tests):
//   g++ -std=c++17 -Iarduino_stub -I../bt_lab_io test_sketch.cpp
//       ../bt_lab_io/btio_protocol.cpp ../bt_lab_io/btio_device.cpp -o test_sketch
#include <cstdio>

#include "Arduino.h"
#include "../bt_lab_io/bt_lab_io.ino"

static int failures = 0;
#define CHECK(cond)                                                  \
  do {                                                               \
    if (!(cond)) {                                                   \
      ++failures;                                                    \
      std::printf("FAIL line %d: %s (latched=0x%02X, tx=%s)\n", __LINE__, #cond, stub::latched, \
                  stub::tx.c_str());                                 \
    }                                                                \
  } while (0)

static void send(const char *body) {
  char buf[BTIO_REPLY_MAX];
  size_t pos = btio_append_str(buf, 0, sizeof buf, body);
  btio_append_checksum(buf, pos, sizeof buf);
  stub::rx += buf;
  stub::tx.clear();
  loop();
}

int main() {
  setup();
  CHECK(stub::latched == 0);
  CHECK(!stub::enabled_before_first_latch);  // zeros were latched before outputs were enabled
  CHECK(stub::pin[7] == LOW);
  CHECK(stub::pin[11] == HIGH && stub::pin[3] == HIGH && stub::pin[6] == HIGH && stub::pin[5] == HIGH);

  const int valve_bit[6] = {2, 3, 1, 4, 5, 7};
  for (int c = 0; c < 6; ++c) {
    char line[32];
    std::snprintf(line, sizeof line, "%d VALVE %d 100", 10 + c, c);
    send(line);
    CHECK(stub::latched == (1 << valve_bit[c]));
    stub::now_ms += 100;
    loop();
    CHECK(stub::latched == 0);
  }
  send("20 RELAY 0 1");
  CHECK(stub::latched == 1 << 0);
  send("21 RELAY 1 1");
  CHECK(stub::latched == ((1 << 0) | (1 << 6)));
  CHECK(stub::tx.find("21 OK RELAY 1 1*") == 0);
  stub::now_ms += 2001;  // host silence beyond the 2 s watchdog
  loop();
  CHECK(stub::latched == 0);
  std::printf("sketch checks done, %d failed\n", failures);
  return failures ? 1 : 0;
}
