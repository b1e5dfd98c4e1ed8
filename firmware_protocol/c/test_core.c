/* Unit checks and a bounded random fuzz driver for the device core (no vectors here: those run through
 * `earl-head-c --stdio`, see ../vectors/run.py). Exit status 0 = all passed. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "head.h"

static int failures;
#define CHECK(cond) do { if (!(cond)) { failures++; fprintf(stderr, "%s:%d: failed: %s\n", __FILE__, __LINE__, #cond); } } while (0)

static unsigned long poses_applied, out_of_limits;

static void count_event(void *context, const struct head_event *e)
{
    (void)context;
    if (!e->is_pose)
        return;
    poses_applied++;
    for (int j = 0; j < PROTO_JOINTS; j++)
        if (e->positions[j] < -1000 || e->positions[j] > 1000)
            out_of_limits++;
}

static uint64_t rng = 0x243F6A8885A308D3ull;
static uint32_t next(void)
{
    rng ^= rng << 13;
    rng ^= rng >> 7;
    rng ^= rng << 17;
    return (uint32_t)(rng >> 32);
}

static void check_reply_is_a_frame(const uint8_t *wire, uint8_t n)
{
    CHECK(n >= 6 && n <= PROTO_MAX_WIRE && wire[0] == 0 && wire[n - 1] == 0);
    uint8_t body[PROTO_MAX_PACKET];
    int len = proto_cobs_decode(wire + 1, (size_t)n - 2, body, sizeof body);
    CHECK(len >= 4);
    if (len >= 4)
        CHECK(proto_crc16(body, (size_t)len, 0xFFFF) == 0); /* CRC over body and crc is 0 for CCITT-FALSE */
}

int main(int argc, char **argv)
{
    unsigned long rounds = argc > 1 ? strtoul(argv[1], 0, 10) : 200000;
    /* CRC-16/CCITT-FALSE check values */
    CHECK(proto_crc16((const uint8_t *)"123456789", 9, 0xFFFF) == 0x29B1);
    CHECK(proto_crc16((const uint8_t *)"", 0, 0xFFFF) == 0xFFFF);
    CHECK(proto_crc16((const uint8_t *)"A", 1, 0xFFFF) == 0xB915);
    /* COBS round trips, zeros and 254-byte runs included */
    for (int round = 0; round < 2000; round++) {
        uint8_t body[300], packet[310], back[300];
        size_t len = next() % 300;
        for (size_t i = 0; i < len; i++)
            body[i] = (next() % 4 == 0) ? 0 : (uint8_t)next();
        size_t n = proto_cobs_encode(body, len, packet);
        CHECK(memchr(packet, 0, n) == 0);
        CHECK(proto_cobs_decode(packet, n, back, sizeof back) == (int)len && !memcmp(body, back, len));
    }
    /* Fuzz: random bytes (zeros frequent, so packets are short and many) and mutated valid frames, fed to
     * a ready device. Nothing may crash, every reply must be a frame, no pose outside the limits. */
    struct head h;
    head_init(&h, 0, 1000, 1, RESET_POWER_ON, "fuzz", count_event, 0);
    uint8_t out[PROTO_MAX_WIRE], hello[PROTO_MAX_WIRE], pose[PROTO_MAX_WIRE];
    uint8_t hello_payload[2] = {PROTO_MAJOR, 0};
    uint8_t hn = (uint8_t)proto_encode(MSG_HELLO, 0, hello_payload, 2, hello);
    uint32_t t = 0;
    unsigned long replies = 0;
    for (unsigned long round = 0; round < rounds; round++) {
        t += next() % 3;
        if (round % 1000 == 0)
            for (uint8_t i = 0; i < hn; i++)
                head_rx_byte(&h, hello[i], t, out);
        uint8_t payload[14];
        for (int i = 0; i < 14; i++)
            payload[i] = (uint8_t)next();
        uint8_t pn = (uint8_t)proto_encode((uint8_t)(1 + next() % 5), (uint8_t)next(), payload, next() % 15, pose);
        if (next() % 2)
            pose[1 + next() % (pn - 1)] ^= (uint8_t)(1 << (next() % 8));
        uint32_t choice = next() % 3;
        uint8_t b = choice == 0 ? 0 : choice == 1 ? (uint8_t)next() : pose[round % pn];
        uint8_t n = head_rx_byte(&h, b, t, out);
        if (n) {
            replies++;
            check_reply_is_a_frame(out, n);
        }
        head_tick(&h, t);
    }
    CHECK(out_of_limits == 0);
    printf("fuzz: %lu bytes, %lu replies, %lu poses applied, %lu outside the limits, rx_errors (u16) %u; %d failures\n",
           rounds, replies, poses_applied, out_of_limits, h.rx_errors, failures);
    return failures ? 1 : 0;
}
