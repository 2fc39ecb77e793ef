/* btio_protocol: the bt-lab I/O line protocol, framing and parsing.
 *
 * Plain C-compatible C++ with no Arduino dependency: the sketch, the host test
 * harness (g++) and the Python emulator (via ctypes) all compile this same file.
 *
 * A request is one ASCII line, at most BTIO_LINE_MAX bytes before the '\n':
 *
 *     <seq> <CMD>[ <arg>]...*<CC>\n
 *
 * seq and args are unsigned decimals 0..65535 without leading zeros, fields are
 * separated by exactly one space, and CC is the CRC-8 (poly 0x07, init 0x00,
 * CRC-8/SMBUS) of every byte before the '*', as two upper-case hex digits.
 * One '\r' right before the '\n' is tolerated.  docs/firmware.md has the rest.
 */
#ifndef BTIO_PROTOCOL_H
#define BTIO_PROTOCOL_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define BTIO_PROTOCOL_VERSION 1
#define BTIO_LINE_MAX 48   /* request bytes before the terminator */
#define BTIO_REPLY_MAX 160 /* reply bytes including "\n" and the NUL */
#define BTIO_MAX_ARGS 2
#define BTIO_NO_SEQ (-1)   /* the request's seq is unknown: replies say "-" */

enum btio_command {
  BTIO_CMD_PING = 0,
  BTIO_CMD_HB,
  BTIO_CMD_STATUS,
  BTIO_CMD_VALVE,
  BTIO_CMD_RELAY,
  BTIO_CMD_OFF,
  BTIO_CMD_WDOG,
  BTIO_CMD_COUNT
};

/* Reasons for refusal; btio_error_name() gives the word sent on the line. */
enum btio_error {
  BTIO_OK = 0,
  BTIO_E_TOO_LONG,
  BTIO_E_BAD_BYTE,
  BTIO_E_NO_CHECKSUM,
  BTIO_E_BAD_CHECKSUM,
  BTIO_E_BAD_SEQ,
  BTIO_E_BAD_COMMAND,
  BTIO_E_BAD_ARGS,
  BTIO_E_BAD_CHANNEL,
  BTIO_E_OUT_OF_RANGE,
  BTIO_E_COUNT
};

struct btio_request {
  int32_t seq;      /* 0..65535, or BTIO_NO_SEQ */
  uint8_t crc;      /* the checksum the request carried */
  uint8_t command;  /* enum btio_command */
  uint8_t n_args;
  uint16_t args[BTIO_MAX_ARGS];
};

/* Framer results. */
enum btio_frame {
  BTIO_FRAME_NONE = 0,     /* byte taken, no line yet (or an empty line) */
  BTIO_FRAME_LINE,         /* a complete line is in framer.line */
  BTIO_FRAME_TOO_LONG,     /* the line overflowed; it was discarded */
  BTIO_FRAME_BAD_BYTE      /* the line held a byte outside 0x20..0x7E */
};

struct btio_framer {
  char line[BTIO_LINE_MAX + 1];
  uint8_t len;
  uint8_t flags; /* internal: overflow, bad byte, pending '\r' */
};

uint8_t btio_crc8(const char *data, size_t len);
const char *btio_error_name(int error);
const char *btio_command_name(int command);

void btio_framer_reset(struct btio_framer *framer);
/* Takes one received byte; never blocks and never stops taking bytes. */
int btio_framer_feed(struct btio_framer *framer, uint8_t byte);

/* Parses one complete line (without terminator).  Returns BTIO_OK or the
 * reason; req->seq is set as soon as the checksum has been verified. */
int btio_parse_line(const char *line, size_t len, struct btio_request *req);

/* Small appenders for building replies without printf; each keeps the buffer
 * NUL-terminated and silently truncates at cap. */
size_t btio_append_str(char *buf, size_t pos, size_t cap, const char *text);
size_t btio_append_uint(char *buf, size_t pos, size_t cap, uint32_t value);
/* Appends "*CC\n" over buf[0..pos). */
size_t btio_append_checksum(char *buf, size_t pos, size_t cap);

#ifdef __cplusplus
}
#endif

#endif
