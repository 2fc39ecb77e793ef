// A host stand-in for the few Arduino calls bt_lab_io.ino makes, recording what the
// sketch does to the pins so that test_sketch.cpp can check the 74HC595 wiring.
#pragma once
#include <stddef.h>
#include <stdint.h>
#include <string>

#define OUTPUT 1
#define HIGH 1
#define LOW 0
#define MSBFIRST 1

namespace stub {
inline uint8_t pin[32];
inline uint8_t shifted = 0;      // the 74HC595's shift stage
inline int latched = -1;         // its output stage (-1: never latched, random at power-up)
inline bool enabled_before_first_latch = false;
inline uint32_t now_ms = 0;
inline std::string rx, tx;
}  // namespace stub

inline void pinMode(uint8_t, uint8_t) {}
inline void digitalWrite(uint8_t p, uint8_t v) {
  if (p == 12 && v == HIGH && stub::pin[12] == LOW) {  // latch rising edge
    if (stub::latched < 0 && stub::pin[7] == LOW) stub::enabled_before_first_latch = true;
    stub::latched = stub::shifted;
  }
  stub::pin[p] = v;
}
inline void shiftOut(uint8_t, uint8_t, uint8_t order, uint8_t value) {
  stub::shifted = order == MSBFIRST ? value : 0;  // the sketch must shift MSB first
}
inline uint32_t millis() { return stub::now_ms; }

struct StubSerial {
  void begin(uint32_t) {}
  int available() { return (int)stub::rx.size(); }
  int read() {
    if (stub::rx.empty()) return -1;
    int c = (unsigned char)stub::rx[0];
    stub::rx.erase(0, 1);
    return c;
  }
  size_t write(const char *data, size_t n) {
    stub::tx.append(data, n);
    return n;
  }
};
inline StubSerial Serial;
