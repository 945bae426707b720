/*
 * The generated PSoC firmware (main.c's start-up and tick ISR, core, bench link, host stubs)
 * as a process fed over its UART, for the sanitizer fuzz and the power-cut / EEPROM tests
 * (tests/bench_support.py builds it: build_uart_controller).
 *
 * argv and stdin: uart_records.h; a pass is a tick-ISR call (once main.c has started the tick
 * interrupt) and the bench link's main-loop poll. stdout at the end: the active table's count,
 * its declared CRC, its CRC recomputed, the link's flags and whether main.c started the tick
 * interrupt.
 */
#include <stdio.h>
#include "project.h"
#include "shaper_core.h"
#include "bench_link.h"
#include "uart_records.h"

extern sg_core_t g_core;

static void pass(void)
{
    uint8_t out[4096];
    if (sg_host_tick_isr != 0) {
        sg_host_tick_isr();
    }
    bench_link_poll(&g_core);
    while (host_uart_tx_pop(out, sizeof out) > 0u) {
    }
}

int main(int argc, char **argv)
{
    int rc = records_power_up(argc, argv);
    if (rc == 0) {
        rc = records_feed(pass);
    }
    if (rc != 0) {
        return rc;
    }
    printf("%u %u %u %u %d\n", (unsigned)g_core.table->count, (unsigned)g_core.table->crc,
           (unsigned)sg_table_crc(g_core.table->toggle_ticks, g_core.table->count),
           (unsigned)bench_link_flags(), sg_host_tick_isr != 0);
    return 0;
}
