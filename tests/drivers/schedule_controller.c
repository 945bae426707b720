/*
 * A scheduled PSoC firmware (main.c's start-up, tick ISR and main-loop pass sg_app_poll: the
 * bench link, the Modbus slave, the hoist encoder and the schedule) as a process fed over its
 * UART, for the schedule power-cut and fuzz tests (tests/test_bench_schedule.py builds it with
 * bench_support.build_uart_controller).
 *
 * argv (all optional): EEPROM file, kill after this many row writes, torn bytes of that row.
 * stdin: records (u16 length, u8 ticks, bytes); each record's bytes go into the UART, then
 * ticks + 1 tick-ISR calls, each followed by a main-loop pass. stdout, after three more
 * passes: the active table's count and CRC, the link's flags, whether the tick interrupt
 * started, whether the schedule is suspended, and the CRC of every table of the schedule in
 * use.
 */
#include <stdio.h>
#include <stdlib.h>
#include "project.h"
#include "shaper_core.h"
#include "shaper_schedule.h"
#include "bench_link.h"

extern sg_core_t g_core;
extern sg_schedule_t g_schedule;
void sg_app_init(void);
void sg_app_poll(void);

static void pass(void)
{
    uint8_t out[4096];
    if (sg_host_tick_isr != 0) {
        sg_host_tick_isr();
    }
    sg_app_poll();
    while (host_uart_tx_pop(out, sizeof out) > 0u) {
    }
}

int main(int argc, char **argv)
{
    static uint8_t data[65536];
    unsigned char head[3];
    const sg_schedule_config_t *cfg;
    unsigned i;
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
            pass();
        }
    }
    for (i = 0u; i < 3u; i++) {
        pass();
    }
    cfg = sg_schedule_config(&g_schedule);
    printf("%u %u %u %d %d", (unsigned)g_core.table->count, (unsigned)g_core.table->crc,
           (unsigned)bench_link_flags(), sg_host_tick_isr != 0,
           sg_schedule_selected(&g_schedule) == SG_SCHEDULE_SUSPENDED);
    for (i = 0u; i <= cfg->segments; i++) {
        printf(" %u", (unsigned)cfg->tables[i]->crc);
    }
    printf("\n");
    return 0;
}
