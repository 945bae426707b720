/*
 * modbus_slave.h - Modbus RTU slave for the operator panel (docs/modbus.md), on its own UART.
 *
 * Division of work, as for the bench link (bench_link.h):
 *
 *   UART RX ISR (the component's own)   buffers received bytes; nothing else.
 *   main loop:  modbus_slave_poll()     frames by t3.5 silence (measured on the tick counter),
 *                                       checks address and CRC-16/MODBUS, answers 03/04/06/16
 *                                       or an exception; reads the core lock-free (below).
 *   tick ISR:   modbus_slave_tick_inputs()  O(1): applies the mode selection to the mode
 *                                       input bit and counts presses and safety-input
 *                                       openings; a handful of instructions, no branches on
 *                                       the table.
 *
 * Reading the core without masking the tick interrupt: every change of the core happens
 * inside one tick ISR, and every tick ISR increments core->now, so a copy of the fields taken
 * between two equal reads of core->now is one tick's consistent state (a sequence lock whose
 * sequence is the tick counter). The only write of the core from here, the reset of the
 * learned time, masks the tick interrupt for a few instructions (shaper_core.h allows it).
 *
 * No register can start motion or bypass the safety input: the ISR hook can only change the
 * mode bit, which the core latches at a press; the joystick and safety bits pass untouched.
 *
 * main.c:   modbus_slave_init(&g_core, table_ok);   after bench_link_init()
 *           in = modbus_slave_tick_inputs(&g_core, in);   in the tick ISR, before the core
 *           modbus_slave_poll(&g_core);              in the main loop
 */
#ifndef MODBUS_SLAVE_H
#define MODBUS_SLAVE_H

#include <stdint.h>
#include <stdbool.h>

#include "shaper_core.h"

/* Largest RTU frame (Modbus over Serial Line: 256 bytes). */
#define MODBUS_MAX_FRAME 256u

/* Bytes parsed per modbus_slave_poll() call (a bounded main-loop pass). */
#ifndef MODBUS_POLL_MAX_BYTES
#define MODBUS_POLL_MAX_BYTES 64u
#endif

/* table_ok: main.c's check of the compiled-in table (false: the tick ISR never runs, the
 * state register says fault). */
void modbus_slave_init(sg_core_t *core, bool table_ok);

void modbus_slave_poll(sg_core_t *core);

uint8_t modbus_slave_tick_inputs(const sg_core_t *core, uint8_t in_bits);

/* Ticks the time base lost (a board with an overrun detector, or the virtual controller when
 * its host falls behind real time, adds them here); the lost_ticks register. */
void modbus_slave_add_lost_ticks(uint16_t n);

/* Main loop, schedule trees: the hoist-schedule segment in force (sg_schedule_selected():
 * 0 = the fallback command, 1..n, 255 = suspended); the segment register. Without a call the
 * register says MB_NO_SEGMENT (one table, no schedule). */
void modbus_slave_set_segment(uint8_t segment);

/* Main loop, schedule trees: the hoist encoder's last reading in mm and whether it is valid
 * and fresh (sg_schedule_hoist_valid/_fresh); the hoist_mm register (MB_NO_HOIST_READING
 * unless reading_ok, and without a call). */
void modbus_slave_set_hoist(uint32_t hoist_mm, bool reading_ok);

/* Diagnostics: good frames for this slave, frames dropped for a bad CRC or overrun. */
uint16_t modbus_slave_frames_ok(void);
uint16_t modbus_slave_frames_bad(void);

#endif /* MODBUS_SLAVE_H */
