/* earl-head-c: the C device core on a host, two ways.
 *
 *   earl-head-c [--link PATH | --no-link] [--watchdog-ms N] [--corrupt P] [--drop P] [--seed N]
 *       Serves a pseudo-terminal exactly as `earl-head-emulator` does: prints the pty path, links PATH
 *       (default /tmp/earl-rig0-head) to it, removes the link on SIGTERM/SIGINT. Each applied pose or
 *       eye colour is printed on stdout ("pose <ms> <seq|-> p0..p5 <duration> host|watchdog",
 *       "eyes <ms> <seq|-> r g b host|watchdog"); stdin takes "reset [reason]", "state", "faults".
 *   earl-head-c --stdio
 *       Reads lines "init <ms> <watchdog_ms> <boot_count> <reset_reason> <firmware-hex>",
 *       "rx <ms> <hex>", "tick <ms>", "state <ms>" and answers each with its events, then
 *       "end <reply-hex>" (or "end <state>"): how the shared vectors drive this core.
 *
 * Time is CLOCK_MONOTONIC in ms since start. This file is the host's; head.c and proto.c are the device's.
 */
#define _XOPEN_SOURCE 700
#define _DEFAULT_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "head.h"

static struct head device;
static char firmware_name[PROTO_MAX_FIRMWARE_NAME + 1] = "earl-head-c 2.0.0";
static volatile sig_atomic_t stopping;

static void on_event(void *context, const struct head_event *e)
{
    (void)context;
    char seq[8] = "-";
    if (e->from_host)
        snprintf(seq, sizeof seq, "%u", e->seq);
    if (e->is_pose)
        printf("pose %lu %s %d %d %d %d %d %d %u %s\n", (unsigned long)e->time_ms, seq, e->positions[0],
               e->positions[1], e->positions[2], e->positions[3], e->positions[4], e->positions[5],
               e->duration_ms, e->from_host ? "host" : "watchdog");
    else
        printf("eyes %lu %s %u %u %u %s\n", (unsigned long)e->time_ms, seq, e->rgb[0], e->rgb[1], e->rgb[2],
               e->from_host ? "host" : "watchdog");
}

static void print_state(uint32_t now_ms)
{
    int16_t p[PROTO_JOINTS];
    head_positions(&device, now_ms, p);
    printf("state ready=%u watchdog_tripped=%u watchdog_armed=%u watchdog_ms=%u rx_errors=%u limit_refused=%u "
           "last_seq=%u applied_any=%u rgb=%u,%u,%u positions=%d,%d,%d,%d,%d,%d\n",
           device.ready, device.watchdog_tripped, device.watchdog_armed, device.watchdog_ms, device.rx_errors,
           device.limit_refused, device.last_seq, device.applied_any, device.rgb[0], device.rgb[1], device.rgb[2],
           p[0], p[1], p[2], p[3], p[4], p[5]);
}

static int hex_value(char c)
{
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

static size_t from_hex(const char *text, uint8_t *out, size_t cap)
{
    size_t n = 0;
    while (text[0] && text[1] && n < cap) {
        int hi = hex_value(text[0]), lo = hex_value(text[1]);
        if (hi < 0 || lo < 0)
            break;
        out[n++] = (uint8_t)(hi << 4 | lo);
        text += 2;
    }
    return n;
}

/* --- stdio mode: the vectors' driver -------------------------------------------------------------- */

static int run_stdio(void)
{
    static char line[1 << 16];
    static uint8_t bytes[1 << 15];
    head_init(&device, 0, HEAD_DEFAULT_WATCHDOG_MS, 1, RESET_POWER_ON, firmware_name, on_event, 0);
    while (fgets(line, sizeof line, stdin)) {
        char word[16] = "", hex[1 << 16 >> 1] = "";
        unsigned long ms = 0, watchdog = 0, boots = 0, reason = 0;
        if (sscanf(line, "%15s", word) != 1)
            continue;
        if (!strcmp(word, "init")) {
            if (sscanf(line, "init %lu %lu %lu %lu %32767s", &ms, &watchdog, &boots, &reason, hex) < 4)
                return 2;
            size_t n = from_hex(hex, (uint8_t *)firmware_name, PROTO_MAX_FIRMWARE_NAME);
            firmware_name[n] = 0;
            head_init(&device, (uint32_t)ms, (uint16_t)watchdog, (uint16_t)boots, (uint8_t)reason, firmware_name,
                      on_event, 0);
            printf("end\n");
        } else if (!strcmp(word, "rx")) {
            if (sscanf(line, "rx %lu %32767s", &ms, hex) < 1)
                return 2;
            size_t n = from_hex(hex, bytes, sizeof bytes);
            static uint8_t reply[1 << 15]; /* events print as they happen, the reply after them */
            size_t r = 0;
            for (size_t i = 0; i < n; i++) {
                uint8_t out[PROTO_MAX_WIRE];
                uint8_t w = head_rx_byte(&device, bytes[i], (uint32_t)ms, out);
                for (uint8_t k = 0; k < w && r < sizeof reply; k++)
                    reply[r++] = out[k];
            }
            if (n == 0)
                head_tick(&device, (uint32_t)ms);
            printf("end ");
            for (size_t i = 0; i < r; i++)
                printf("%02x", reply[i]);
            printf("\n");
        } else if (!strcmp(word, "tick")) {
            sscanf(line, "tick %lu", &ms);
            head_tick(&device, (uint32_t)ms);
            printf("end\n");
        } else if (!strcmp(word, "state")) {
            sscanf(line, "state %lu", &ms);
            printf("end ");
            print_state((uint32_t)ms);
        } else {
            return 2;
        }
        fflush(stdout);
    }
    return 0;
}

/* --- pty mode: the emulator ------------------------------------------------------------------------ */

struct faults {
    double drop, corrupt;
    uint64_t state;
    unsigned long dropped, corrupted;
};

static double next_uniform(struct faults *f)
{
    f->state ^= f->state << 13; /* xorshift64 */
    f->state ^= f->state >> 7;
    f->state ^= f->state << 17;
    return (double)(f->state >> 11) / 9007199254740992.0;
}

static size_t inject(struct faults *f, uint8_t *data, size_t n)
{
    if (f->drop <= 0 && f->corrupt <= 0)
        return n;
    size_t w = 0;
    for (size_t i = 0; i < n; i++) {
        if (next_uniform(f) < f->drop) {
            f->dropped++;
            continue;
        }
        uint8_t b = data[i];
        if (next_uniform(f) < f->corrupt) {
            f->corrupted++;
            b ^= (uint8_t)(1 + (unsigned)(next_uniform(f) * 255));
        }
        data[w++] = b;
    }
    return w;
}

static uint32_t now_ms(void)
{
    static struct timespec start;
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    if (!start.tv_sec && !start.tv_nsec)
        start = t;
    return (uint32_t)((t.tv_sec - start.tv_sec) * 1000 + (t.tv_nsec - start.tv_nsec) / 1000000);
}

static void on_signal(int sig)
{
    (void)sig;
    stopping = 1;
}

static void write_all(int fd, const uint8_t *data, size_t n)
{
    while (n > 0) {
        ssize_t w = write(fd, data, n);
        if (w < 0) {
            if (errno == EAGAIN || errno == EINTR) {
                struct pollfd p = {.fd = fd, .events = POLLOUT};
                poll(&p, 1, 5);
                if (stopping)
                    return;
                continue;
            }
            fprintf(stderr, "earl-head-c: write failed (%s); reply dropped\n", strerror(errno));
            return;
        }
        data += w;
        n -= (size_t)w;
    }
}

static int run_pty(const char *link, unsigned watchdog_ms, struct faults *in, struct faults *out_faults)
{
    int master = posix_openpt(O_RDWR | O_NOCTTY);
    if (master < 0 || grantpt(master) || unlockpt(master)) {
        fprintf(stderr, "earl-head-c: cannot open a pty: %s\n", strerror(errno));
        return 1;
    }
    const char *path = ptsname(master);
    /* Keep the slave open too, so that the host closing the port does not hang up the master. */
    int slave = open(path, O_RDWR | O_NOCTTY);
    struct termios raw;
    if (slave < 0 || tcgetattr(slave, &raw)) {
        fprintf(stderr, "earl-head-c: cannot open %s: %s\n", path, strerror(errno));
        return 1;
    }
    cfmakeraw(&raw);
    tcsetattr(slave, TCSANOW, &raw);
    fcntl(master, F_SETFL, fcntl(master, F_GETFL) | O_NONBLOCK);
    char temp[4096];
    if (link) {
        snprintf(temp, sizeof temp, "%s.%ld.tmp", link, (long)getpid());
        unlink(temp);
        if (symlink(path, temp) || rename(temp, link)) { /* atomic: a host never sees the link missing */
            fprintf(stderr, "earl-head-c: cannot link %s: %s\n", link, strerror(errno));
            return 1;
        }
    }
    uint16_t boots = 1;
    head_init(&device, now_ms(), (uint16_t)watchdog_ms, boots, RESET_POWER_ON, firmware_name, on_event, 0);
    printf("%s\n", path);
    fflush(stdout);
    fprintf(stderr, "earl-head-c: head emulator on %s%s%s%s\n", path, link ? " (link " : "", link ? link : "",
            link ? ")" : "");
    int stdin_open = 1;
    char command[256];
    size_t command_len = 0;
    while (!stopping) {
        struct pollfd fds[2] = {{.fd = master, .events = POLLIN}, {.fd = 0, .events = POLLIN}};
        int ready = poll(fds, stdin_open ? 2 : 1, 5);
        uint32_t t = now_ms();
        if (ready > 0 && (fds[0].revents & POLLIN)) {
            uint8_t data[4096], reply[4096 + PROTO_MAX_WIRE];
            ssize_t n = read(master, data, sizeof data);
            size_t r = 0;
            if (n > 0) {
                size_t kept = inject(in, data, (size_t)n);
                for (size_t i = 0; i < kept; i++) {
                    uint8_t wire[PROTO_MAX_WIRE];
                    uint8_t w = head_rx_byte(&device, data[i], t, wire);
                    if (r + w > sizeof reply) {
                        fflush(stdout);
                        write_all(master, reply, inject(out_faults, reply, r));
                        r = 0;
                    }
                    memcpy(reply + r, wire, w);
                    r += w;
                }
            }
            fflush(stdout); /* the events before the reply: a host that saw an Ack finds its pose logged */
            if (r)
                write_all(master, reply, inject(out_faults, reply, r));
        }
        if (stdin_open && ready > 0 && (fds[1].revents & (POLLIN | POLLHUP))) {
            char c;
            ssize_t n = read(0, &c, 1);
            if (n <= 0) {
                stdin_open = 0; /* no controller: keep serving */
            } else if (c != '\n' && command_len < sizeof command - 1) {
                command[command_len++] = c;
            } else if (c == '\n') {
                command[command_len] = 0;
                command_len = 0;
                unsigned reason = RESET_BROWN_OUT;
                if (!strncmp(command, "reset", 5)) { /* a reboot with the port open: no handshake, neutral */
                    sscanf(command, "reset %u", &reason);
                    head_init(&device, t, (uint16_t)watchdog_ms, ++boots, (uint8_t)reason, firmware_name, on_event, 0);
                    printf("reset %u\n", boots);
                } else if (!strcmp(command, "state")) {
                    print_state(t);
                } else if (!strcmp(command, "faults")) {
                    printf("faults %lu %lu %lu %lu\n", in->corrupted, out_faults->corrupted, in->dropped,
                           out_faults->dropped);
                }
            }
        }
        head_tick(&device, now_ms());
        fflush(stdout);
    }
    if (link) {
        char target[4096];
        ssize_t n = readlink(link, target, sizeof target - 1);
        if (n > 0) {
            target[n] = 0;
            if (!strcmp(target, path))
                unlink(link);
        }
    }
    close(slave);
    close(master);
    fprintf(stderr, "earl-head-c: stopped\n");
    return 0;
}

static int usage(const char *why)
{
    fprintf(stderr, "usage: earl-head-c [--stdio] [--link PATH | --no-link] [--watchdog-ms N] "
                    "[--corrupt P] [--drop P] [--seed N]\nearl-head-c: error: %s\n", why);
    return 2;
}

int main(int argc, char **argv)
{
    const char *link = "/tmp/earl-rig0-head";
    unsigned long watchdog_ms = HEAD_DEFAULT_WATCHDOG_MS, seed = 0;
    struct faults in = {0}, out = {0};
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i], *value = i + 1 < argc ? argv[i + 1] : 0;
        if (!strcmp(a, "--stdio"))
            return run_stdio();
        if (!strcmp(a, "--no-link")) {
            link = 0;
            continue;
        }
        if (!value)
            return usage("a value is missing");
        i++;
        if (!strcmp(a, "--link")) link = value;
        else if (!strcmp(a, "--watchdog-ms")) watchdog_ms = strtoul(value, 0, 10);
        else if (!strcmp(a, "--corrupt")) in.corrupt = out.corrupt = atof(value);
        else if (!strcmp(a, "--drop")) in.drop = out.drop = atof(value);
        else if (!strcmp(a, "--seed")) seed = strtoul(value, 0, 10);
        else return usage("unknown option");
    }
    if (watchdog_ms < HEAD_WATCHDOG_MIN_MS || watchdog_ms > HEAD_WATCHDOG_MAX_MS)
        return usage("--watchdog-ms must be in [100, 10000]");
    if (in.corrupt < 0 || in.corrupt > 1 || in.drop < 0 || in.drop > 1)
        return usage("fault rates must be in [0, 1]");
    in.state = 0x9E3779B97F4A7C15ull ^ seed;
    out.state = 0xD1B54A32D192ED03ull ^ (seed + 1);
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigaction(SIGTERM, &sa, 0);
    sigaction(SIGINT, &sa, 0);
    return run_pty(link, (unsigned)watchdog_ms, &in, &out);
}
