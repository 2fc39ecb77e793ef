/* btio_protocol: framing and strict parsing of request lines. */
#include "btio_protocol.h"

#define FLAG_OVERFLOW 0x01
#define FLAG_BAD_BYTE 0x02
#define FLAG_CR 0x04

static const char *const ERROR_NAMES[BTIO_E_COUNT] = {
    "ok",           "too_long",    "bad_byte",   "no_checksum",
    "bad_checksum", "bad_seq",     "bad_command", "bad_args",
    "bad_channel",  "out_of_range"};

static const char *const COMMAND_NAMES[BTIO_CMD_COUNT] = {
    "PING", "HB", "STATUS", "VALVE", "RELAY", "OFF", "WDOG"};

static const uint8_t COMMAND_ARGS[BTIO_CMD_COUNT] = {0, 0, 0, 2, 2, 0, 1};

uint8_t btio_crc8(const char *data, size_t len) {
  uint8_t crc = 0;
  for (size_t i = 0; i < len; ++i) {
    crc ^= (uint8_t)data[i];
    for (int bit = 0; bit < 8; ++bit)
      crc = (uint8_t)((crc & 0x80) ? (crc << 1) ^ 0x07 : (crc << 1));
  }
  return crc;
}

const char *btio_error_name(int error) {
  return (error >= 0 && error < BTIO_E_COUNT) ? ERROR_NAMES[error] : "unknown";
}

const char *btio_command_name(int command) {
  return (command >= 0 && command < BTIO_CMD_COUNT) ? COMMAND_NAMES[command] : "?";
}

void btio_framer_reset(struct btio_framer *framer) {
  framer->len = 0;
  framer->flags = 0;
  framer->line[0] = '\0';
}

int btio_framer_feed(struct btio_framer *framer, uint8_t byte) {
  if (byte == '\n') {
    uint8_t flags = framer->flags;
    uint8_t len = framer->len;
    framer->line[len] = '\0';
    framer->len = 0;
    framer->flags = 0;
    if (flags & FLAG_OVERFLOW) return BTIO_FRAME_TOO_LONG;
    if (flags & FLAG_BAD_BYTE) return BTIO_FRAME_BAD_BYTE;
    return len ? BTIO_FRAME_LINE : BTIO_FRAME_NONE;
  }
  if (framer->flags & FLAG_CR) {
    /* a '\r' not followed by '\n' is a stray control byte */
    framer->flags = (uint8_t)((framer->flags & ~FLAG_CR) | FLAG_BAD_BYTE);
  }
  if (byte == '\r') {
    framer->flags |= FLAG_CR;
    return BTIO_FRAME_NONE;
  }
  if (byte < 0x20 || byte > 0x7E) framer->flags |= FLAG_BAD_BYTE;
  if (framer->len >= BTIO_LINE_MAX) {
    framer->flags |= FLAG_OVERFLOW; /* keep discarding until the newline */
    return BTIO_FRAME_NONE;
  }
  framer->line[framer->len++] = (char)byte;
  return BTIO_FRAME_NONE;
}

static int hex_value(char c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'A' && c <= 'F') return c - 'A' + 10;
  return -1;
}

/* Strict unsigned decimal: 1..5 digits, no leading zero, at most 65535. */
static int parse_u16(const char *text, size_t len, uint16_t *out) {
  if (len == 0 || len > 5) return 0;
  if (len > 1 && text[0] == '0') return 0;
  uint32_t value = 0;
  for (size_t i = 0; i < len; ++i) {
    if (text[i] < '0' || text[i] > '9') return 0;
    value = value * 10u + (uint32_t)(text[i] - '0');
  }
  if (value > 65535u) return 0;
  *out = (uint16_t)value;
  return 1;
}

static int token_equals(const char *token, size_t len, const char *word) {
  size_t i = 0;
  for (; i < len; ++i)
    if (word[i] == '\0' || word[i] != token[i]) return 0;
  return word[i] == '\0';
}

int btio_parse_line(const char *line, size_t len, struct btio_request *req) {
  req->seq = BTIO_NO_SEQ;
  req->crc = 0;
  req->command = 0;
  req->n_args = 0;
  req->args[0] = req->args[1] = 0;

  if (len > BTIO_LINE_MAX) return BTIO_E_TOO_LONG;
  for (size_t i = 0; i < len; ++i)
    if ((uint8_t)line[i] < 0x20 || (uint8_t)line[i] > 0x7E) return BTIO_E_BAD_BYTE;
  if (len < 3 || line[len - 3] != '*') return BTIO_E_NO_CHECKSUM;
  int hi = hex_value(line[len - 2]);
  int lo = hex_value(line[len - 1]);
  if (hi < 0 || lo < 0) return BTIO_E_BAD_CHECKSUM;
  uint8_t crc = (uint8_t)(hi * 16 + lo);
  size_t body = len - 3;
  if (btio_crc8(line, body) != crc) return BTIO_E_BAD_CHECKSUM;
  req->crc = crc;

  /* The seq first, so that every later refusal can name it. */
  size_t i = 0;
  while (i < body && line[i] != ' ') ++i;
  uint16_t seq;
  if (!parse_u16(line, i, &seq)) return BTIO_E_BAD_SEQ;
  req->seq = seq;
  if (i == body) return BTIO_E_BAD_COMMAND;

  /* Then the command and its arguments, split on single spaces. */
  const char *tokens[1 + BTIO_MAX_ARGS];
  size_t lengths[1 + BTIO_MAX_ARGS];
  size_t n_tokens = 0;
  size_t start = i + 1;
  for (size_t j = start; j <= body; ++j) {
    if (j == body || line[j] == ' ') {
      if (n_tokens == 1 + BTIO_MAX_ARGS) return BTIO_E_BAD_ARGS; /* too many fields */
      if (j == start) return n_tokens == 0 ? BTIO_E_BAD_COMMAND : BTIO_E_BAD_ARGS;
      tokens[n_tokens] = line + start;
      lengths[n_tokens] = j - start;
      ++n_tokens;
      start = j + 1;
    }
  }

  int command = -1;
  for (int c = 0; c < BTIO_CMD_COUNT; ++c)
    if (token_equals(tokens[0], lengths[0], COMMAND_NAMES[c])) command = c;
  if (command < 0) return BTIO_E_BAD_COMMAND;
  req->command = (uint8_t)command;

  size_t n_args = n_tokens - 1;
  if (n_args != COMMAND_ARGS[command]) return BTIO_E_BAD_ARGS;
  for (size_t a = 0; a < n_args; ++a)
    if (!parse_u16(tokens[1 + a], lengths[1 + a], &req->args[a])) return BTIO_E_BAD_ARGS;
  req->n_args = (uint8_t)n_args;
  return BTIO_OK;
}

size_t btio_append_str(char *buf, size_t pos, size_t cap, const char *text) {
  while (*text && pos + 1 < cap) buf[pos++] = *text++;
  if (pos < cap) buf[pos] = '\0';
  return pos;
}

size_t btio_append_uint(char *buf, size_t pos, size_t cap, uint32_t value) {
  char digits[10];
  int n = 0;
  do {
    digits[n++] = (char)('0' + value % 10u);
    value /= 10u;
  } while (value);
  while (n > 0 && pos + 1 < cap) buf[pos++] = digits[--n];
  if (pos < cap) buf[pos] = '\0';
  return pos;
}

size_t btio_append_checksum(char *buf, size_t pos, size_t cap) {
  static const char HEX[] = "0123456789ABCDEF";
  uint8_t crc = btio_crc8(buf, pos);
  char tail[5] = {'*', HEX[crc >> 4], HEX[crc & 0x0F], '\n', '\0'};
  return btio_append_str(buf, pos, cap, tail);
}
