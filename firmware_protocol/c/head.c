/* The device's state machine, SPEC.md sections 3-7; firmware_protocol/device.py is the same in Python. */
#include "head.h"

static const int16_t JOINT_LOW[PROTO_JOINTS] = {-1000, -1000, -1000, -1000, -1000, -1000};
static const int16_t JOINT_HIGH[PROTO_JOINTS] = {1000, 1000, 1000, 1000, 1000, 1000};
static const uint16_t JOINT_MAX_SPEED[PROTO_JOINTS] = {4000, 3000, 3000, 3000, 5000, 5000}; /* units/s */

static uint16_t get_u16(const uint8_t *p) { return (uint16_t)(p[0] << 8 | p[1]); }
static void put_u16(uint8_t *p, uint16_t v) { p[0] = (uint8_t)(v >> 8); p[1] = (uint8_t)v; }

/* --- motion: all joints arrive together, none faster than its limit ------------------------------ */

void head_positions(const struct head *h, uint32_t now_ms, int16_t out[PROTO_JOINTS])
{
    const struct head_motion *m = &h->motion;
    uint32_t elapsed = now_ms - m->t0_ms;
    for (int j = 0; j < PROTO_JOINTS; j++) {
        if (elapsed >= m->move_ms) {
            out[j] = m->target[j];
        } else {
            int32_t delta = (int32_t)m->target[j] - m->start[j];
            out[j] = (int16_t)(m->start[j] + delta * (int32_t)elapsed / (int32_t)m->move_ms); /* C99 truncates */
        }
    }
}

static void move_to(struct head *h, const int16_t target[PROTO_JOINTS], uint16_t duration_ms, uint32_t now_ms)
{
    int16_t now[PROTO_JOINTS];
    head_positions(h, now_ms, now);
    uint16_t move_ms = duration_ms;
    for (int j = 0; j < PROTO_JOINTS; j++) {
        int32_t distance = target[j] > now[j] ? target[j] - now[j] : now[j] - target[j];
        int32_t needed = (distance * 1000 + JOINT_MAX_SPEED[j] - 1) / JOINT_MAX_SPEED[j];
        if (needed > move_ms)
            move_ms = (uint16_t)needed;
        h->motion.start[j] = now[j];
        h->motion.target[j] = target[j];
    }
    h->motion.t0_ms = now_ms;
    h->motion.move_ms = move_ms;
}

static int moving(const struct head *h, uint32_t now_ms)
{
    int16_t now[PROTO_JOINTS];
    head_positions(h, now_ms, now);
    for (int j = 0; j < PROTO_JOINTS; j++)
        if (now[j] != h->motion.target[j])
            return 1;
    return 0;
}

static void emit(struct head *h, struct head_event *e, uint32_t now_ms)
{
    e->time_ms = now_ms;
    if (h->on_event)
        h->on_event(h->event_context, e);
}

/* --- lifecycle and watchdog ---------------------------------------------------------------------- */

void head_init(struct head *h, uint32_t now_ms, uint16_t watchdog_ms, uint16_t boot_count, uint8_t reset_reason,
               const char *firmware, head_event_fn on_event, void *event_context)
{
    uint8_t *raw = (uint8_t *)h;
    for (unsigned i = 0; i < sizeof *h; i++)
        raw[i] = 0;
    uint8_t len = 0;
    while (firmware[len] && len < PROTO_MAX_FIRMWARE_NAME)
        len++;
    h->firmware = firmware;
    h->firmware_len = len;
    h->boot_watchdog_ms = h->watchdog_ms = watchdog_ms;
    h->boot_count = boot_count;
    h->reset_reason = reset_reason;
    h->boot_ms = h->last_feed_ms = h->nack_refill_ms = now_ms;
    h->on_event = on_event;
    h->event_context = event_context;
    h->nack_tokens = HEAD_NACK_BURST;
    h->rgb[0] = h->rgb[1] = h->rgb[2] = HEAD_NEUTRAL_RGB;
    h->motion.t0_ms = now_ms; /* start = target = neutral (0), move_ms = 0 */
}

void head_tick(struct head *h, uint32_t now_ms)
{
    if (!h->watchdog_armed || (uint32_t)(now_ms - h->last_feed_ms) <= h->watchdog_ms)
        return;
    static const int16_t neutral[PROTO_JOINTS] = {0};
    h->watchdog_armed = 0; /* once per silence */
    h->watchdog_tripped = 1;
    h->dup_len = 0; /* a pose resent after this must move the head again */
    move_to(h, neutral, HEAD_WATCHDOG_RETURN_MS, now_ms);
    h->rgb[0] = h->rgb[1] = h->rgb[2] = HEAD_NEUTRAL_RGB;
    struct head_event e = {.is_pose = 1, .duration_ms = HEAD_WATCHDOG_RETURN_MS};
    emit(h, &e, now_ms);
    struct head_event eyes = {.rgb = {HEAD_NEUTRAL_RGB, HEAD_NEUTRAL_RGB, HEAD_NEUTRAL_RGB}};
    emit(h, &eyes, now_ms);
}

/* --- requests ------------------------------------------------------------------------------------ */

static int take_nack_token(struct head *h, uint32_t now_ms)
{
    uint32_t refills = (uint32_t)(now_ms - h->nack_refill_ms) / HEAD_NACK_REFILL_MS;
    if (refills > 0) {
        uint32_t tokens = h->nack_tokens + refills;
        h->nack_tokens = (uint8_t)(tokens > HEAD_NACK_BURST ? HEAD_NACK_BURST : tokens);
        h->nack_refill_ms += refills * HEAD_NACK_REFILL_MS;
    }
    if (h->nack_tokens == 0)
        return 0;
    h->nack_tokens--;
    return 1;
}

static uint8_t reply_code(uint8_t seq, uint8_t code, uint8_t *out)
{
    if (code == ERR_NONE)
        return (uint8_t)proto_encode(MSG_ACK, seq, 0, 0, out);
    return (uint8_t)proto_encode(MSG_NACK, seq, &code, 1, out);
}

static uint8_t status_reply(struct head *h, uint8_t seq, uint32_t now_ms, uint8_t *out)
{
    uint8_t p[PROTO_STATUS_PAYLOAD];
    int16_t pos[PROTO_JOINTS];
    head_positions(h, now_ms, pos);
    for (int j = 0; j < PROTO_JOINTS; j++)
        put_u16(p + 2 * j, (uint16_t)pos[j]);
    p[12] = h->rgb[0];
    p[13] = h->rgb[1];
    p[14] = h->rgb[2];
    p[15] = (uint8_t)((moving(h, now_ms) ? FLAG_MOVING : 0) | (h->watchdog_tripped ? FLAG_WATCHDOG : 0) |
                      (h->ready ? FLAG_READY : 0) | (h->applied_any ? FLAG_APPLIED : 0));
    put_u16(p + 16, h->rx_errors);
    put_u16(p + 18, h->limit_refused);
    p[20] = h->last_seq;
    put_u16(p + 21, h->boot_count);
    p[23] = h->reset_reason;
    uint32_t up = now_ms - h->boot_ms;
    p[24] = (uint8_t)(up >> 24);
    p[25] = (uint8_t)(up >> 16);
    p[26] = (uint8_t)(up >> 8);
    p[27] = (uint8_t)up;
    return (uint8_t)proto_encode(MSG_STATUS, seq, p, sizeof p, out);
}

static uint8_t hello(struct head *h, const struct proto_frame *f, uint8_t *out)
{
    h->dup_len = 0; /* a new session: a restarted host's seq 0 is never taken for a retry */
    if (f->payload[0] != PROTO_MAJOR) {
        h->ready = 0;
        return reply_code(f->seq, ERR_VERSION_MISMATCH, out);
    }
    h->ready = 1;
    h->watchdog_ms = h->boot_watchdog_ms;
    uint8_t p[3 + PROTO_MAX_FIRMWARE_NAME] = {PROTO_MAJOR, PROTO_MINOR, PROTO_JOINTS};
    for (uint8_t i = 0; i < h->firmware_len; i++)
        p[3 + i] = (uint8_t)h->firmware[i];
    return (uint8_t)proto_encode(MSG_HELLO_REPLY, f->seq, p, 3u + h->firmware_len, out);
}

/* SetPose, SetEyes, SetWatchdog: returns ERR_NONE (Ack) or the refusal. */
static uint8_t command(struct head *h, const struct proto_frame *f, uint32_t now_ms)
{
    const uint8_t *p = f->payload;
    if (f->type == MSG_SET_POSE) {
        int16_t target[PROTO_JOINTS];
        uint16_t duration = get_u16(p + 2 * PROTO_JOINTS);
        if (duration > HEAD_MAX_DURATION_MS)
            return ERR_BAD_VALUE;
        for (int j = 0; j < PROTO_JOINTS; j++) {
            target[j] = (int16_t)get_u16(p + 2 * j);
            if (target[j] < JOINT_LOW[j] || target[j] > JOINT_HIGH[j]) {
                h->limit_refused++;
                return ERR_JOINT_LIMIT; /* nothing is applied */
            }
        }
        move_to(h, target, duration, now_ms);
        h->watchdog_tripped = 0;
        h->last_seq = f->seq;
        h->applied_any = 1;
        struct head_event e = {.is_pose = 1, .from_host = 1, .seq = f->seq, .duration_ms = duration};
        for (int j = 0; j < PROTO_JOINTS; j++)
            e.positions[j] = target[j];
        emit(h, &e, now_ms);
        return ERR_NONE;
    }
    if (f->type == MSG_SET_EYES) {
        h->rgb[0] = p[0];
        h->rgb[1] = p[1];
        h->rgb[2] = p[2];
        h->last_seq = f->seq;
        h->applied_any = 1;
        struct head_event e = {.from_host = 1, .seq = f->seq, .rgb = {p[0], p[1], p[2]}};
        emit(h, &e, now_ms);
        return ERR_NONE;
    }
    uint16_t timeout = get_u16(p); /* MSG_SET_WATCHDOG */
    if (timeout < HEAD_WATCHDOG_MIN_MS || timeout > HEAD_WATCHDOG_MAX_MS)
        return ERR_BAD_VALUE;
    h->watchdog_ms = timeout;
    return ERR_NONE;
}

static uint8_t handle_valid(struct head *h, const struct proto_frame *f, uint32_t now_ms, uint8_t *out)
{
    if (f->type == MSG_HELLO)
        return hello(h, f, out);
    if (!h->ready)
        return reply_code(f->seq, ERR_NOT_READY, out);
    if (f->type == MSG_GET_STATUS)
        return status_reply(h, f->seq, now_ms, out);
    if (h->dup_len == f->len) {
        uint8_t same = 1;
        for (uint8_t i = 0; i < f->len && same; i++)
            same = h->dup_body[i] == f->body[i];
        if (same)
            return reply_code(f->seq, h->dup_reply, out); /* a retry whose reply was lost */
    }
    uint8_t code = command(h, f, now_ms);
    for (uint8_t i = 0; i < f->len; i++)
        h->dup_body[i] = f->body[i];
    h->dup_len = f->len;
    h->dup_reply = code;
    return reply_code(f->seq, code, out);
}

static uint8_t handle_packet(struct head *h, uint32_t now_ms, uint8_t *out)
{
    static struct proto_frame frame; /* static: keeps 80 bytes off a small stack */
    uint8_t seq;
    enum proto_error error = h->rx_overflow ? ERR_BAD_FRAME : proto_decode_request(h->rx, h->rx_len, &frame, &seq);
    if (h->rx_overflow)
        seq = 0;
    if (error != ERR_NONE) { /* a bad frame: counted, never fed to the watchdog, Nacked if the budget allows */
        h->rx_errors++;
        return take_nack_token(h, now_ms) ? reply_code(seq, (uint8_t)error, out) : 0;
    }
    uint8_t n = handle_valid(h, &frame, now_ms, out);
    if (out[2] != MSG_NACK) { /* out[1] is the COBS code, out[2] the type: only accepted frames feed it */
        h->last_feed_ms = now_ms;
        h->watchdog_armed = 1;
    }
    return n;
}

void head_rx_overrun(struct head *h)
{
    h->rx_overflow = 1;
}

uint8_t head_rx_byte(struct head *h, uint8_t byte, uint32_t now_ms, uint8_t out[PROTO_MAX_WIRE])
{
    head_tick(h, now_ms);
    if (byte != 0) {
        if (h->rx_len < PROTO_MAX_PACKET)
            h->rx[h->rx_len++] = byte;
        else
            h->rx_overflow = 1; /* dropped up to the next 0x00, then refused as BAD_FRAME */
        return 0;
    }
    if (h->rx_len == 0 && !h->rx_overflow)
        return 0; /* an empty packet: ignored */
    uint8_t n = handle_packet(h, now_ms, out);
    h->rx_len = 0;
    h->rx_overflow = 0;
    return n;
}
