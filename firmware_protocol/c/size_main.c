/* A minimal firmware main for `make size`: links the core as a microcontroller would use it, so the figure
 * includes what the linker pulls in (libgcc division), with fake UART/timer/servo registers. */
#include "head.h"
static struct head device;
volatile uint8_t uart_byte, uart_out;
volatile uint32_t millis;
volatile int16_t servo[PROTO_JOINTS];
int main(void)
{
    head_init(&device, 0, 1000, 1, RESET_POWER_ON, "earl-head 2.0.0", 0, 0);
    for (;;) {
        uint8_t out[PROTO_MAX_WIRE];
        uint8_t n = head_rx_byte(&device, uart_byte, millis, out);
        for (uint8_t i = 0; i < n; i++) uart_out = out[i];
        head_tick(&device, millis);
        int16_t p[PROTO_JOINTS];
        head_positions(&device, millis, p);
        for (int j = 0; j < PROTO_JOINTS; j++) servo[j] = p[j];
    }
}
