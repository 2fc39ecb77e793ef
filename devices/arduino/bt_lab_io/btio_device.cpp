/* btio_device: executes parsed requests against the valve/relay state. */
#include "btio_device.h"

static int time_reached(uint32_t now, uint32_t deadline) {
  return (int32_t)(now - deadline) >= 0;
}

/* The framer NUL-terminates a line and refuses NUL bytes inside it. */
static size_t line_length(const char *line) {
  size_t n = 0;
  while (line[n]) ++n;
  return n;
}

static uint16_t clamp_u16(uint16_t value, uint16_t lo, uint16_t hi) {
  return value < lo ? lo : (value > hi ? hi : value);
}

void btio_device_init(struct btio_device *dev, uint8_t n_valves, uint8_t n_relays,
                      uint16_t valve_cap_ms, uint16_t watchdog_ms) {
  btio_framer_reset(&dev->framer);
  dev->n_valves = (uint8_t)clamp_u16(n_valves, 1, BTIO_MAX_VALVES);
  dev->n_relays = (uint8_t)clamp_u16(n_relays, 1, BTIO_MAX_RELAYS);
  dev->valve_cap_ms = valve_cap_ms ? valve_cap_ms : 1;
  dev->watchdog_ms = clamp_u16(watchdog_ms, BTIO_WATCHDOG_MIN_MS, BTIO_WATCHDOG_MAX_MS);
  dev->valves = 0;
  dev->relays = 0;
  for (int c = 0; c < BTIO_MAX_VALVES; ++c) dev->valve_deadline[c] = 0;
  dev->host_seen_ms = 0;
  dev->armed = 0;
  dev->trips = 0;
  dev->last_seq = BTIO_NO_SEQ;
  dev->last_crc = 0;
  dev->last_reply_len = 0;
  dev->last_reply[0] = '\0';
}

void btio_device_all_off(struct btio_device *dev) {
  dev->valves = 0;
  dev->relays = 0;
}

void btio_device_tick(struct btio_device *dev, uint32_t valve_ms, uint32_t host_ms) {
  for (uint8_t c = 0; c < dev->n_valves; ++c)
    if ((dev->valves >> c & 1u) && time_reached(valve_ms, dev->valve_deadline[c]))
      dev->valves = (uint8_t)(dev->valves & ~(1u << c));
  if (dev->armed && (uint32_t)(host_ms - dev->host_seen_ms) > dev->watchdog_ms) {
    btio_device_all_off(dev);
    dev->armed = 0;
    dev->trips = (uint16_t)(dev->trips + 1u);
    dev->last_seq = BTIO_NO_SEQ; /* the host that may retry is gone */
    dev->last_reply_len = 0;
  }
}

static size_t begin_reply(char *reply, size_t cap, int32_t seq) {
  reply[0] = '\0';
  if (seq == BTIO_NO_SEQ) return btio_append_str(reply, 0, cap, "-");
  return btio_append_uint(reply, 0, cap, (uint32_t)seq);
}

static size_t refuse(char *reply, size_t cap, int32_t seq, int error) {
  size_t pos = begin_reply(reply, cap, seq);
  pos = btio_append_str(reply, pos, cap, " ERR ");
  pos = btio_append_str(reply, pos, cap, btio_error_name(error));
  return btio_append_checksum(reply, pos, cap);
}

static size_t append_bits(char *reply, size_t pos, size_t cap, uint8_t mask, uint8_t n) {
  for (uint8_t c = 0; c < n; ++c) pos = btio_append_str(reply, pos, cap, (mask >> c & 1u) ? "1" : "0");
  return pos;
}

static size_t execute(struct btio_device *dev, const struct btio_request *req,
                      uint32_t valve_ms, char *reply, size_t cap) {
  const uint16_t *a = req->args;
  switch (req->command) {
    case BTIO_CMD_VALVE:
      if (a[0] >= dev->n_valves) return refuse(reply, cap, req->seq, BTIO_E_BAD_CHANNEL);
      if (a[1] > dev->valve_cap_ms) return refuse(reply, cap, req->seq, BTIO_E_OUT_OF_RANGE);
      if (a[1] == 0) {
        dev->valves = (uint8_t)(dev->valves & ~(1u << a[0]));
      } else {
        dev->valves = (uint8_t)(dev->valves | (1u << a[0]));
        dev->valve_deadline[a[0]] = valve_ms + a[1]; /* re-arms an open valve */
      }
      break;
    case BTIO_CMD_RELAY:
      if (a[0] >= dev->n_relays) return refuse(reply, cap, req->seq, BTIO_E_BAD_CHANNEL);
      if (a[1] > 1) return refuse(reply, cap, req->seq, BTIO_E_OUT_OF_RANGE);
      if (a[1]) dev->relays = (uint8_t)(dev->relays | (1u << a[0]));
      else dev->relays = (uint8_t)(dev->relays & ~(1u << a[0]));
      break;
    case BTIO_CMD_WDOG:
      if (a[0] < BTIO_WATCHDOG_MIN_MS || a[0] > BTIO_WATCHDOG_MAX_MS)
        return refuse(reply, cap, req->seq, BTIO_E_OUT_OF_RANGE);
      dev->watchdog_ms = a[0];
      break;
    case BTIO_CMD_OFF:
      btio_device_all_off(dev);
      break;
    default: /* PING, HB, STATUS change nothing */
      break;
  }

  size_t pos = begin_reply(reply, cap, req->seq);
  pos = btio_append_str(reply, pos, cap, " OK ");
  if (req->command == BTIO_CMD_PING) {
    pos = btio_append_str(reply, pos, cap, "PONG ");
    pos = btio_append_uint(reply, pos, cap, BTIO_PROTOCOL_VERSION);
  } else if (req->command == BTIO_CMD_STATUS) {
    pos = btio_append_str(reply, pos, cap, "STATUS V=");
    pos = append_bits(reply, pos, cap, dev->valves, dev->n_valves);
    pos = btio_append_str(reply, pos, cap, " R=");
    pos = append_bits(reply, pos, cap, dev->relays, dev->n_relays);
    pos = btio_append_str(reply, pos, cap, " LEFT=");
    for (uint8_t c = 0; c < dev->n_valves; ++c) {
      uint32_t left = (dev->valves >> c & 1u) ? dev->valve_deadline[c] - valve_ms : 0u;
      if (c) pos = btio_append_str(reply, pos, cap, ",");
      pos = btio_append_uint(reply, pos, cap, left);
    }
    pos = btio_append_str(reply, pos, cap, " WD=");
    pos = btio_append_uint(reply, pos, cap, dev->watchdog_ms);
    pos = btio_append_str(reply, pos, cap, " CAP=");
    pos = btio_append_uint(reply, pos, cap, dev->valve_cap_ms);
    pos = btio_append_str(reply, pos, cap, " TRIPS=");
    pos = btio_append_uint(reply, pos, cap, dev->trips);
  } else {
    /* echo the command and its arguments: the host checks what was done */
    pos = btio_append_str(reply, pos, cap, btio_command_name(req->command));
    for (uint8_t i = 0; i < req->n_args; ++i) {
      pos = btio_append_str(reply, pos, cap, " ");
      pos = btio_append_uint(reply, pos, cap, req->args[i]);
    }
  }
  return btio_append_checksum(reply, pos, cap);
}

static size_t remember(struct btio_device *dev, const struct btio_request *req,
                       const char *reply, size_t len) {
  dev->last_seq = req->seq;
  dev->last_crc = req->crc;
  dev->last_reply_len = 0;
  if (len < sizeof dev->last_reply) {
    for (size_t i = 0; i <= len; ++i) dev->last_reply[i] = reply[i];
    dev->last_reply_len = (uint8_t)len;
  }
  return len;
}

size_t btio_device_feed(struct btio_device *dev, uint8_t byte, uint32_t valve_ms,
                        uint32_t host_ms, char *reply, size_t reply_cap) {
  if (reply_cap == 0) return 0;
  reply[0] = '\0';
  int frame = btio_framer_feed(&dev->framer, byte);
  if (frame == BTIO_FRAME_NONE) return 0;
  btio_device_tick(dev, valve_ms, host_ms);
  if (frame == BTIO_FRAME_TOO_LONG) return refuse(reply, reply_cap, BTIO_NO_SEQ, BTIO_E_TOO_LONG);
  if (frame == BTIO_FRAME_BAD_BYTE) return refuse(reply, reply_cap, BTIO_NO_SEQ, BTIO_E_BAD_BYTE);

  struct btio_request req;
  int error = btio_parse_line(dev->framer.line, line_length(dev->framer.line), &req);
  if (error == BTIO_E_TOO_LONG || error == BTIO_E_BAD_BYTE || error == BTIO_E_NO_CHECKSUM ||
      error == BTIO_E_BAD_CHECKSUM)
    return refuse(reply, reply_cap, BTIO_NO_SEQ, error); /* not from a host we can trust */

  /* A good checksum proves a live host: feed the watchdog. */
  dev->host_seen_ms = host_ms;
  dev->armed = 1;
  if (req.seq == BTIO_NO_SEQ) return refuse(reply, reply_cap, BTIO_NO_SEQ, error);

  if (req.seq == dev->last_seq && req.crc == dev->last_crc && dev->last_reply_len) {
    /* A retry of the request just answered: replay, do not act twice. */
    size_t len = dev->last_reply_len < reply_cap - 1 ? dev->last_reply_len : reply_cap - 1;
    for (size_t i = 0; i < len; ++i) reply[i] = dev->last_reply[i];
    reply[len] = '\0';
    return len;
  }
  size_t len = error ? refuse(reply, reply_cap, req.seq, error)
                     : execute(dev, &req, valve_ms, reply, reply_cap);
  return remember(dev, &req, reply, len);
}

uint8_t btio_device_valves(const struct btio_device *dev) { return dev->valves; }
uint8_t btio_device_relays(const struct btio_device *dev) { return dev->relays; }
uint16_t btio_device_trips(const struct btio_device *dev) { return dev->trips; }

uint32_t btio_device_valve_deadline(const struct btio_device *dev, uint8_t channel) {
  return channel < BTIO_MAX_VALVES ? dev->valve_deadline[channel] : 0u;
}

size_t btio_device_size(void) { return sizeof(struct btio_device); }
