/*
 * uart_records.h - what the UART controller drivers (uart_controller.c, schedule_controller.c)
 * share: the power-up with the EEPROM arguments, and the records on stdin.
 *
 * argv (all optional): EEPROM file, kill after this many row writes, torn bytes of that row.
 * stdin: records (u16 length, u8 ticks, bytes); each record's bytes go into the UART, then
 * ticks + 1 passes of the driver's own tick-and-main-loop step.
 */
#ifndef UART_RECORDS_H
#define UART_RECORDS_H

#include <stdio.h>
#include <stdlib.h>
#include "project.h"

void sg_app_init(void);

/* EEPROM file and power cut from argv, main.c's start-up, the mode switch and the safety
 * relay on. 0, or the exit status for an EEPROM path the host stand-in refuses. */
static int records_power_up(int argc, char **argv)
{
    if ((argc > 1) && (host_eeprom_set_path(argv[1]) != 0)) {
        return 4;
    }
    if (argc > 3) {
        host_eeprom_kill_after((int32_t)atol(argv[2]), (uint8_t)atoi(argv[3]));
    }
    sg_app_init();
    sg_host_pins[SG_HOST_PIN_MODE] = 1u;
    sg_host_pins[SG_HOST_PIN_SAFETY] = 1u;
    return 0;
}

/* Every record of stdin into the UART, each followed by ticks + 1 calls of pass().
 * 0, or 3 for a record cut short. */
static int records_feed(void (*pass)(void))
{
    static uint8_t data[65536];
    unsigned char head[3];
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
    return 0;
}

#endif
