/* btio_device: the state machine behind the protocol (valves, relays, watchdog).
 *
 * It owns no pins and reads no clock.  The caller passes two millisecond counts:
 *   valve_ms  times valve openings ("VALVE c ms"),
 *   host_ms   times host silence for the watchdog.
 * On the board both are millis().  The emulator passes simulated time for
 * valve_ms and wall (monotonic) time for host_ms; docs/firmware.md says why.
 * Both counters may wrap at 2^32; all comparisons are wrap-safe.
 *
 * The caller reads btio_device_valves()/btio_device_relays() after each call and
 * drives the outputs when they changed.
 */
#ifndef BTIO_DEVICE_H
#define BTIO_DEVICE_H

#include "btio_protocol.h"

#ifdef __cplusplus
extern "C" {
#endif

#define BTIO_MAX_VALVES 8
#define BTIO_MAX_RELAYS 8
#define BTIO_WATCHDOG_MIN_MS 100
#define BTIO_WATCHDOG_MAX_MS 60000

struct btio_device {
  struct btio_framer framer;
  uint8_t n_valves;
  uint8_t n_relays;
  uint16_t valve_cap_ms;   /* longest single opening a VALVE command may ask */
  uint16_t watchdog_ms;    /* host silence after which everything turns off */
  uint8_t valves;          /* bit c set: valve c open */
  uint8_t relays;          /* bit c set: relay c on */
  uint32_t valve_deadline[BTIO_MAX_VALVES]; /* valve_ms at which valve c closes */
  uint32_t host_seen_ms;   /* host_ms of the last request with a good checksum */
  uint8_t armed;           /* the host has spoken since boot or the last trip */
  uint16_t trips;          /* how often the watchdog has fired */
  int32_t last_seq;        /* the last answered request, for duplicate replay */
  uint8_t last_crc;
  uint8_t last_reply_len;
  char last_reply[BTIO_REPLY_MAX];
};

/* n_valves, n_relays are clamped to 1..8; watchdog_ms to 100..60000. */
void btio_device_init(struct btio_device *dev, uint8_t n_valves, uint8_t n_relays,
                      uint16_t valve_cap_ms, uint16_t watchdog_ms);

/* Takes one received byte.  When it completes a line, the line is executed or
 * refused and the reply (ending in "\n", NUL-terminated) is written to reply;
 * returns its length, or 0 when there is nothing to send. */
size_t btio_device_feed(struct btio_device *dev, uint8_t byte, uint32_t valve_ms,
                        uint32_t host_ms, char *reply, size_t reply_cap);

/* Closes valves whose time is up and fires the watchdog; call it often. */
void btio_device_tick(struct btio_device *dev, uint32_t valve_ms, uint32_t host_ms);

/* Everything off (valves closed, relays off). */
void btio_device_all_off(struct btio_device *dev);

uint8_t btio_device_valves(const struct btio_device *dev);
uint8_t btio_device_relays(const struct btio_device *dev);
uint16_t btio_device_trips(const struct btio_device *dev);
uint32_t btio_device_valve_deadline(const struct btio_device *dev, uint8_t channel);
size_t btio_device_size(void); /* sizeof(struct btio_device), for ctypes */

#ifdef __cplusplus
}
#endif

#endif
