/* Framing and decoding for the device side; see proto.h and ../SPEC.md section 1. */
#include "proto.h"

uint16_t proto_crc16(const uint8_t *data, size_t len, uint16_t crc)
{
    /* Bitwise, no table: 512 bytes of flash saved; 64 bytes at most per frame. */
    for (size_t i = 0; i < len; i++) {
        crc ^= (uint16_t)(data[i] << 8);
        for (int bit = 0; bit < 8; bit++)
            crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
    }
    return crc;
}

int proto_cobs_decode(const uint8_t *packet, size_t len, uint8_t *out, size_t cap)
{
    size_t in = 0, n = 0;
    while (in < len) {
        uint8_t code = packet[in++];
        if (code == 0)
            return -1;
        size_t end = in + code - 1;
        if (end > len)
            return -1; /* a length code pointing past the end */
        while (in < end) {
            if (packet[in] == 0 || n >= cap)
                return -1;
            out[n++] = packet[in++];
        }
        if (in < len && code < 0xFF) {
            if (n >= cap)
                return -1;
            out[n++] = 0;
        }
    }
    return (int)n;
}

size_t proto_cobs_encode(const uint8_t *body, size_t len, uint8_t *out)
{
    size_t code_at = 0, n = 1;
    uint8_t code = 1;
    for (size_t i = 0; i < len; i++) {
        if (body[i] == 0) {
            out[code_at] = code;
            code_at = n++;
            code = 1;
        } else {
            out[n++] = body[i];
            if (++code == 0xFF) {
                out[code_at] = code;
                code_at = n++;
                code = 1;
            }
        }
    }
    out[code_at] = code;
    return n;
}

static uint8_t payload_size(uint8_t type)
{
    switch (type) {
    case MSG_HELLO: return 2;
    case MSG_SET_POSE: return 2 * PROTO_JOINTS + 2;
    case MSG_SET_EYES: return 3;
    case MSG_GET_STATUS: return 0;
    case MSG_SET_WATCHDOG: return 2;
    default: return 0xFF; /* not a request: device messages sent to a device are unknown there */
    }
}

enum proto_error proto_decode_request(const uint8_t *packet, size_t len, struct proto_frame *frame, uint8_t *seq)
{
    *seq = 0; /* BAD_FRAME has no trustworthy seq */
    if (len == 0 || len > PROTO_MAX_PACKET)
        return ERR_BAD_FRAME;
    int n = proto_cobs_decode(packet, len, frame->body, sizeof frame->body);
    if (n < 4 || n > PROTO_MAX_FRAME)
        return ERR_BAD_FRAME;
    frame->len = (uint8_t)n;
    frame->type = frame->body[0];
    frame->seq = *seq = frame->body[1];
    uint16_t received = (uint16_t)(frame->body[n - 2] << 8 | frame->body[n - 1]);
    if (proto_crc16(frame->body, (size_t)n - 2, 0xFFFF) != received)
        return ERR_BAD_CRC;
    uint8_t want = payload_size(frame->type);
    if (want == 0xFF)
        return ERR_UNKNOWN_TYPE;
    frame->payload = frame->body + 2;
    frame->payload_len = (uint8_t)(n - 4);
    if (frame->payload_len != want)
        return ERR_BAD_LENGTH;
    return ERR_NONE;
}

size_t proto_encode(uint8_t type, uint8_t seq, const uint8_t *payload, size_t payload_len, uint8_t *out)
{
    uint8_t body[PROTO_MAX_FRAME];
    size_t n = 0;
    body[n++] = type;
    body[n++] = seq;
    for (size_t i = 0; i < payload_len && n < PROTO_MAX_FRAME - 2; i++)
        body[n++] = payload[i];
    uint16_t crc = proto_crc16(body, n, 0xFFFF);
    body[n++] = (uint8_t)(crc >> 8);
    body[n++] = (uint8_t)crc;
    out[0] = 0; /* leading delimiter: SPEC.md section 1 */
    size_t w = 1 + proto_cobs_encode(body, n, out + 1);
    out[w++] = 0;
    return w;
}
