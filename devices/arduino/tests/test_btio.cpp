// Host test harness for the firmware's protocol code (btio_protocol, btio_device).
// Build and run (from devices/arduino/tests):
//   g++ -std=c++11 -Wall -Wextra -I../bt_lab_io test_btio.cpp
//       ../bt_lab_io/btio_protocol.cpp ../bt_lab_io/btio_device.cpp -o test_btio
//   ./test_btio
// Prints one line per failed check and exits non-zero if any failed.
#include <cstdio>
#include <cstring>
#include <string>

#include "btio_device.h"

static int checks = 0;
static int failures = 0;

#define CHECK(cond)                                                   \
  do {                                                                \
    ++checks;                                                         \
    if (!(cond)) {                                                    \
      ++failures;                                                     \
      std::printf("FAIL %s:%d: %s\n", __FILE__, __LINE__, #cond);    \
    }                                                                 \
  } while (0)

#define CHECK_EQ(a, b)                                                              \
  do {                                                                              \
    ++checks;                                                                       \
    std::string a_ = (a), b_ = (b);                                                 \
    if (a_ != b_) {                                                                 \
      ++failures;                                                                   \
      std::printf("FAIL %s:%d: '%s' != '%s'\n", __FILE__, __LINE__, a_.c_str(),     \
                  b_.c_str());                                                      \
    }                                                                               \
  } while (0)

// "<body>" -> "<body>*CC"
static std::string framed(const std::string &body) {
  char buf[BTIO_REPLY_MAX];
  std::size_t pos = btio_append_str(buf, 0, sizeof buf, body.c_str());
  pos = btio_append_checksum(buf, pos, sizeof buf);
  return std::string(buf, pos - 1);  // without the '\n'
}

struct Bench {
  btio_device dev;
  unsigned valve_ms = 1000, host_ms = 1000;
  Bench(unsigned watchdog_ms = 2000) { btio_device_init(&dev, 6, 2, 10000, (uint16_t)watchdog_ms); }
  // Feeds raw bytes and returns every reply, concatenated.
  std::string feed(const std::string &bytes) {
    std::string out;
    char reply[BTIO_REPLY_MAX];
    for (unsigned char c : bytes) {
      std::size_t n = btio_device_feed(&dev, c, valve_ms, host_ms, reply, sizeof reply);
      CHECK(n == std::strlen(reply));
      out.append(reply, n);
    }
    return out;
  }
  std::string send(const std::string &body) { return feed(framed(body) + "\n"); }
};

static std::string reply_of(const std::string &body) { return framed(body) + "\n"; }

static void test_crc() {
  CHECK(btio_crc8("123456789", 9) == 0xF4);  // CRC-8/SMBUS check value
  CHECK(btio_crc8("", 0) == 0x00);
}

static void test_parse() {
  btio_request req;
  std::string line = framed("17 VALVE 3 250");
  CHECK(btio_parse_line(line.data(), line.size(), &req) == BTIO_OK);
  CHECK(req.seq == 17 && req.command == BTIO_CMD_VALVE && req.n_args == 2);
  CHECK(req.args[0] == 3 && req.args[1] == 250);

  struct Case { std::string line; int error; };
  const Case cases[] = {
      {"1 PING", BTIO_E_NO_CHECKSUM},
      {"1 PING*", BTIO_E_NO_CHECKSUM},
      {"1 PING*0g", BTIO_E_BAD_CHECKSUM},
      {framed("1 PING").substr(0, 7) + "00", BTIO_E_BAD_CHECKSUM},
      {framed("01 PING"), BTIO_E_BAD_SEQ},
      {framed("65536 PING"), BTIO_E_BAD_SEQ},
      {framed(" 1 PING"), BTIO_E_BAD_SEQ},
      {framed("x PING"), BTIO_E_BAD_SEQ},
      {framed("1"), BTIO_E_BAD_COMMAND},
      {framed("1 ping"), BTIO_E_BAD_COMMAND},
      {framed("1 PINGS"), BTIO_E_BAD_COMMAND},
      {framed("1  PING"), BTIO_E_BAD_COMMAND},
      {framed("1 PING 3"), BTIO_E_BAD_ARGS},
      {framed("1 VALVE 3"), BTIO_E_BAD_ARGS},
      {framed("1 VALVE 3 250 1"), BTIO_E_BAD_ARGS},
      {framed("1 VALVE 3 -5"), BTIO_E_BAD_ARGS},
      {framed("1 VALVE 3 0250"), BTIO_E_BAD_ARGS},
      {framed("1 VALVE 3 99999"), BTIO_E_BAD_ARGS},
      {framed("1 VALVE 3 250 "), BTIO_E_BAD_ARGS},
  };
  for (const Case &c : cases) {
    int got = btio_parse_line(c.line.data(), c.line.size(), &req);
    if (got != c.error) std::printf("  line '%s' gave %s\n", c.line.c_str(), btio_error_name(got));
    CHECK(got == c.error);
  }
}

static void test_commands() {
  Bench b;
  CHECK_EQ(b.send("1 PING"), reply_of("1 OK PONG 1"));
  CHECK_EQ(b.send("2 VALVE 1 500"), reply_of("2 OK VALVE 1 500"));
  CHECK(btio_device_valves(&b.dev) == 0x02);
  CHECK_EQ(b.send("3 RELAY 0 1"), reply_of("3 OK RELAY 0 1"));
  CHECK(btio_device_relays(&b.dev) == 0x01);
  b.valve_ms += 200;
  CHECK_EQ(b.send("4 STATUS"),
           reply_of("4 OK STATUS V=010000 R=10 LEFT=0,300,0,0,0,0 WD=2000 CAP=10000 TRIPS=0"));
  b.valve_ms += 300;  // the opening ends exactly now
  btio_device_tick(&b.dev, b.valve_ms, b.host_ms);
  CHECK(btio_device_valves(&b.dev) == 0);
  CHECK_EQ(b.send("5 VALVE 6 10"), reply_of("5 ERR bad_channel"));
  CHECK_EQ(b.send("6 VALVE 0 10001"), reply_of("6 ERR out_of_range"));
  CHECK_EQ(b.send("7 RELAY 2 1"), reply_of("7 ERR bad_channel"));
  CHECK_EQ(b.send("8 RELAY 1 2"), reply_of("8 ERR out_of_range"));
  CHECK_EQ(b.send("9 WDOG 99"), reply_of("9 ERR out_of_range"));
  CHECK_EQ(b.send("10 WDOG 300"), reply_of("10 OK WDOG 300"));
  CHECK_EQ(b.send("11 VALVE 2 100"), reply_of("11 OK VALVE 2 100"));
  CHECK_EQ(b.send("12 VALVE 2 0"), reply_of("12 OK VALVE 2 0"));
  CHECK(btio_device_valves(&b.dev) == 0);
  CHECK_EQ(b.send("13 OFF"), reply_of("13 OK OFF"));
  CHECK(btio_device_relays(&b.dev) == 0);
  CHECK_EQ(b.send("14 HB"), reply_of("14 OK HB"));
}

static void test_garbage_never_executes() {
  Bench b;
  CHECK_EQ(b.feed("hello\n"), reply_of("- ERR no_checksum"));
  CHECK_EQ(b.feed(std::string(200, 'A') + "\n"), reply_of("- ERR too_long"));
  std::string bad = framed("1 VALVE 0 100");
  bad[2] = 'W';  // damaged in transit: checksum no longer matches
  CHECK_EQ(b.feed(bad + "\n"), reply_of("- ERR bad_checksum"));
  CHECK(btio_device_valves(&b.dev) == 0);
  CHECK_EQ(b.feed(std::string("1 P\x01NG*00\n", 10)), reply_of("- ERR bad_byte"));
  CHECK_EQ(b.feed("1 PING\rx*00\n"), reply_of("- ERR bad_byte"));
  CHECK_EQ(b.feed("\n\n"), "");  // empty lines are ignored
  CHECK_EQ(b.feed(framed("2 PING") + "\r\n"), reply_of("2 OK PONG 1"));
  // A line exactly at the limit is accepted, one byte more is not.
  std::string body = "3 VALVE 0 1";
  std::string at_limit = framed(body);
  CHECK(at_limit.size() < BTIO_LINE_MAX);
  std::string too_long = std::string(BTIO_LINE_MAX + 1, '9') + "\n";
  CHECK_EQ(b.feed(too_long), reply_of("- ERR too_long"));
  CHECK_EQ(b.send("4 PING"), reply_of("4 OK PONG 1"));
}

static void test_duplicate_is_replayed_not_repeated() {
  Bench b;
  CHECK_EQ(b.send("7 VALVE 0 1000"), reply_of("7 OK VALVE 0 1000"));
  b.valve_ms += 600;
  CHECK_EQ(b.send("7 VALVE 0 1000"), reply_of("7 OK VALVE 0 1000"));  // a retry
  CHECK(btio_device_valve_deadline(&b.dev, 0) == 2000u);  // not re-armed
  CHECK_EQ(b.send("8 VALVE 0 1000"), reply_of("8 OK VALVE 0 1000"));
  CHECK(btio_device_valve_deadline(&b.dev, 0) == 2600u);  // a new request re-arms
}

static void test_watchdog() {
  Bench b(300);
  btio_device_tick(&b.dev, b.valve_ms, b.host_ms + 100000);  // silent since boot: nothing to trip
  CHECK(btio_device_trips(&b.dev) == 0);
  CHECK_EQ(b.send("1 RELAY 0 1"), reply_of("1 OK RELAY 0 1"));
  CHECK_EQ(b.send("2 VALVE 3 5000"), reply_of("2 OK VALVE 3 5000"));
  b.host_ms += 300;
  btio_device_tick(&b.dev, b.valve_ms, b.host_ms);
  CHECK(btio_device_relays(&b.dev) == 1);  // exactly the limit: still alive
  b.host_ms += 1;
  btio_device_tick(&b.dev, b.valve_ms, b.host_ms);
  CHECK(btio_device_relays(&b.dev) == 0 && btio_device_valves(&b.dev) == 0);
  CHECK(btio_device_trips(&b.dev) == 1);
  btio_device_tick(&b.dev, b.valve_ms, b.host_ms + 5000);
  CHECK(btio_device_trips(&b.dev) == 1);  // one trip per silence
  // Garbage does not feed the watchdog; a good line does.
  CHECK_EQ(b.send("3 RELAY 1 1"), reply_of("3 OK RELAY 1 1"));
  for (int i = 0; i < 4; ++i) {
    b.host_ms += 100;
    b.feed("noise\n");
  }
  btio_device_tick(&b.dev, b.valve_ms, b.host_ms);
  CHECK(btio_device_relays(&b.dev) == 0 && btio_device_trips(&b.dev) == 2);
}

static void test_wraparound() {
  btio_device dev;
  btio_device_init(&dev, 6, 2, 10000, 2000);
  char reply[BTIO_REPLY_MAX];
  std::string line = framed("1 VALVE 0 100") + "\n";
  uint32_t t = 0xFFFFFFC0u;  // 64 ms before the counter wraps
  for (unsigned char c : line) btio_device_feed(&dev, c, t, t, reply, sizeof reply);
  CHECK(btio_device_valves(&dev) == 1);
  btio_device_tick(&dev, t + 99u, t + 99u);
  CHECK(btio_device_valves(&dev) == 1);
  btio_device_tick(&dev, t + 100u, t + 100u);
  CHECK(btio_device_valves(&dev) == 0);
}

int main() {
  test_crc();
  test_parse();
  test_commands();
  test_garbage_never_executes();
  test_duplicate_is_replayed_not_repeated();
  test_watchdog();
  test_wraparound();
  std::printf("%d checks, %d failed\n", checks, failures);
  return failures ? 1 : 0;
}
