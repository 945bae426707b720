/*
 * The generated PSoC firmware (main.c's start-up and tick ISR, core, bench link, host stubs)
 * as a process fed over its UART, for the sanitizer fuzz and the power-cut / EEPROM tests
 * (tests/bench_support.py builds it: build_uart_controller).
 *
 * argv (all optional): EEPROM file, kill after this many row writes, torn bytes of that row.
 * stdin: records (u16 length, u8 ticks, bytes); each record's bytes go into the UART, then
 * ticks + 1 tick-ISR calls (once main.c has started the tick interrupt), each followed by a
 * main-loop pass. stdout at the end: the active table's count, its declared CRC, its CRC
 * recomputed, the link's flags and whether main.c started the tick interrupt.
 */
#include <stdio.h>
#include <stdlib.h>
#include "project.h"
#include "shaper_core.h"
#include "bench_link.h"

extern sg_core_t g_core;
void sg_app_init(void);

int main(int argc, char **argv)
{
    static uint8_t data[65536];
    uint8_t out[4096];
    unsigned char head[3];
    if ((argc > 1) && (host_eeprom_set_path(argv[1]) != 0)) {
        return 4;
    }
    if (argc > 3) {
        host_eeprom_kill_after((int32_t)atol(argv[2]), (uint8_t)atoi(argv[3]));
    }
    sg_app_init();
    sg_host_pins[SG_HOST_PIN_MODE] = 1u;
    sg_host_pins[SG_HOST_PIN_SAFETY] = 1u;
    while (fread(head, 1u, 3u, stdin) == 3u) {
        size_t n = (size_t)head[0] | ((size_t)head[1] << 8);
        unsigned k;
        if (fread(data, 1u, n, stdin) != n) {
            return 3;
        }
        (void)host_uart_rx_push(data, n);
        for (k = 0u; k <= head[2]; k++) {
            if (sg_host_tick_isr != 0) {
                sg_host_tick_isr();
            }
            bench_link_poll(&g_core);
            while (host_uart_tx_pop(out, sizeof out) > 0u) {
            }
        }
    }
    printf("%u %u %u %u %d\n", (unsigned)g_core.table->count, (unsigned)g_core.table->crc,
           (unsigned)sg_table_crc(g_core.table->toggle_ticks, g_core.table->count),
           (unsigned)bench_link_flags(), sg_host_tick_isr != 0);
    return 0;
}
