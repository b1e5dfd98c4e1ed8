/* EARL head device core (protocol 2.0): receiver, state machine, motion, watchdog. See ../SPEC.md.
 * No heap, no stdio, fixed buffers. The port calls head_rx_byte() for every received byte and
 * head_tick() at least every 10 ms, and drives the servos from head_positions(). */
#ifndef EARL_HEAD_H
#define EARL_HEAD_H

#include <stdint.h>

#include "proto.h"

#define HEAD_DEFAULT_WATCHDOG_MS 1000
#define HEAD_WATCHDOG_MIN_MS 100
#define HEAD_WATCHDOG_MAX_MS 10000
#define HEAD_WATCHDOG_RETURN_MS 500
#define HEAD_MAX_DURATION_MS 10000
#define HEAD_NACK_BURST 4
#define HEAD_NACK_REFILL_MS 10
#define HEAD_NEUTRAL_RGB 40

enum head_reset_reason { RESET_UNKNOWN = 0, RESET_POWER_ON = 1, RESET_BROWN_OUT = 2,
                         RESET_HARDWARE_WATCHDOG = 3, RESET_SOFTWARE = 4, RESET_PIN = 5 };

/* What the device did, for the port's log (and the tests' proof that no wrong pose was applied). */
struct head_event {
    uint8_t is_pose;      /* 1: a pose, 0: an eye colour */
    uint8_t from_host;    /* 0: the watchdog did it */
    uint8_t seq;          /* valid when from_host */
    int16_t positions[PROTO_JOINTS];
    uint16_t duration_ms;
    uint8_t rgb[3];
    uint32_t time_ms;
};

typedef void (*head_event_fn)(void *context, const struct head_event *event);

struct head_motion {
    int16_t start[PROTO_JOINTS];
    int16_t target[PROTO_JOINTS];
    uint32_t t0_ms;
    uint16_t move_ms;
};

struct head {
    /* set by head_init, constant after */
    const char *firmware;
    uint8_t firmware_len;
    uint16_t boot_watchdog_ms;
    uint16_t boot_count;
    uint8_t reset_reason;
    uint32_t boot_ms;
    head_event_fn on_event;
    void *event_context;
    /* receiver */
    uint8_t rx[PROTO_MAX_PACKET];
    uint8_t rx_len;
    uint8_t rx_overflow;
    /* session */
    uint8_t ready;
    uint16_t watchdog_ms;
    uint8_t watchdog_armed;
    uint8_t watchdog_tripped;
    uint32_t last_feed_ms;
    /* duplicate detection: the last command frame answered while ready, and its reply code */
    uint8_t dup_body[PROTO_MAX_FRAME];
    uint8_t dup_len; /* 0: nothing remembered */
    uint8_t dup_reply; /* ERR_NONE: Ack */
    /* Nack rate limit for bad frames */
    uint8_t nack_tokens;
    uint32_t nack_refill_ms;
    /* what Status reports */
    struct head_motion motion;
    uint8_t rgb[3];
    uint16_t rx_errors;
    uint16_t limit_refused;
    uint8_t last_seq;
    uint8_t applied_any;
};

void head_init(struct head *h, uint32_t now_ms, uint16_t watchdog_ms, uint16_t boot_count, uint8_t reset_reason,
               const char *firmware, head_event_fn on_event, void *event_context);

/* One received byte; writes a reply (at most PROTO_MAX_WIRE bytes) to `out` and returns its length. */
uint8_t head_rx_byte(struct head *h, uint8_t byte, uint32_t now_ms, uint8_t out[PROTO_MAX_WIRE]);

/* The UART lost bytes (overrun, ring full): the packet in progress is refused at its 0x00 (BAD_FRAME). */
void head_rx_overrun(struct head *h);

/* Runs the watchdog. */
void head_tick(struct head *h, uint32_t now_ms);

void head_positions(const struct head *h, uint32_t now_ms, int16_t out[PROTO_JOINTS]);

#endif
