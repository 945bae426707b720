/*
 * A scheduled PSoC firmware (main.c's start-up, tick ISR and main-loop pass sg_app_poll: the
 * bench link, the Modbus slave, the hoist encoder and the schedule) as a process fed over its
 * UART, for the schedule power-cut and fuzz tests (tests/test_bench_schedule.py builds it with
 * bench_support.build_uart_controller).
 *
 * argv and stdin: uart_records.h; a pass is a tick-ISR call and main.c's main-loop pass
 * sg_app_poll. stdout, after three more
 * passes: the active table's count and CRC, the link's flags, whether the tick interrupt
 * started, whether the schedule is suspended, and the CRC of every table of the schedule in
 * use.
 */
#include <stdio.h>
#include "project.h"
#include "shaper_core.h"
#include "shaper_schedule.h"
#include "bench_link.h"
#include "uart_records.h"

extern sg_core_t g_core;
extern sg_schedule_t g_schedule;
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
    const sg_schedule_config_t *cfg;
    unsigned i;
    int rc = records_power_up(argc, argv);
    if (rc == 0) {
        rc = records_feed(pass);
    }
    if (rc != 0) {
        return rc;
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
