/* EARL head protocol 2.0: framing (COBS + CRC-16/CCITT-FALSE) and message layout. See ../SPEC.md.
 * No heap, no stdio: this file and proto.c are what a microcontroller links. */
#ifndef EARL_PROTO_H
#define EARL_PROTO_H

#include <stddef.h>
#include <stdint.h>

#define PROTO_MAJOR 2
#define PROTO_MINOR 0
#define PROTO_MAX_FRAME 64  /* decoded body: type, seq, payload, crc */
#define PROTO_MAX_PACKET 65 /* COBS-encoded body, delimiters not counted */
#define PROTO_MAX_WIRE (PROTO_MAX_PACKET + 2) /* leading 0x00, packet, trailing 0x00 */
#define PROTO_MAX_FIRMWARE_NAME 32
#define PROTO_JOINTS 6

enum proto_type {
    MSG_HELLO = 0x01, MSG_SET_POSE = 0x02, MSG_SET_EYES = 0x03, MSG_GET_STATUS = 0x04, MSG_SET_WATCHDOG = 0x05,
    MSG_ACK = 0x80, MSG_NACK = 0x81, MSG_HELLO_REPLY = 0x82, MSG_STATUS = 0x83
};

enum proto_error {
    ERR_NONE = 0, ERR_BAD_FRAME = 1, ERR_BAD_CRC = 2, ERR_UNKNOWN_TYPE = 3, ERR_BAD_LENGTH = 4,
    ERR_BAD_VALUE = 5, ERR_JOINT_LIMIT = 6, ERR_NOT_READY = 7, ERR_VERSION_MISMATCH = 8
};

enum proto_flag { FLAG_MOVING = 0x01, FLAG_WATCHDOG = 0x02, FLAG_READY = 0x04, FLAG_APPLIED = 0x08 };

#define PROTO_STATUS_PAYLOAD 28

uint16_t proto_crc16(const uint8_t *data, size_t len, uint16_t crc);

/* COBS-decode `packet` (no delimiters) into `out` (room for `cap`); returns the decoded length or -1. */
int proto_cobs_decode(const uint8_t *packet, size_t len, uint8_t *out, size_t cap);

/* COBS-encode `body` into `out` (room for len + len/254 + 1); returns the encoded length. */
size_t proto_cobs_encode(const uint8_t *body, size_t len, uint8_t *out);

/* A request as decoded by a device: `body` holds type, seq, payload, crc. */
struct proto_frame {
    uint8_t body[PROTO_MAX_PACKET];
    uint8_t len;
    uint8_t type;
    uint8_t seq;
    const uint8_t *payload;
    uint8_t payload_len;
};

/* Decode one packet as a device does: checks in SPEC.md's precedence order (framing, CRC, type,
 * length). Returns ERR_NONE or the Nack code; `*seq` is the seq the Nack carries. */
enum proto_error proto_decode_request(const uint8_t *packet, size_t len, struct proto_frame *frame, uint8_t *seq);

/* Encode a frame (type, seq, payload) as it goes on the wire: 0x00, COBS(body + crc), 0x00.
 * `out` needs PROTO_MAX_WIRE bytes; returns the bytes written. */
size_t proto_encode(uint8_t type, uint8_t seq, const uint8_t *payload, size_t payload_len, uint8_t *out);

#endif
