/*
 * sg_harness.h - what the two host harnesses share (sg_harness.c defines it;
 * sg_schedule_harness.c is only ever compiled together with it): the status codes the
 * Python side translates (emulator/targets/psoc5lp.py, _ERRORS) and the log of output edges,
 * one (invocation index, output bits) per change, that both hand back.
 */
#ifndef SG_HARNESS_H
#define SG_HARNESS_H

#include <stdbool.h>
#include <stdint.h>

#define SGH_OK 0
#define SGH_TABLE_INVALID (-1)
#define SGH_TABLE_CRC (-2)
#define SGH_OUT_FULL (-3)
#define SGH_EVENTS_UNSORTED (-4)
#define SGH_SCHEDULE_INVALID (-5)

typedef struct {
    uint32_t max_out;
    uint32_t *out_index;
    uint8_t *out_bits;
    uint32_t *n_out;
    uint8_t prev;       /* the outputs are all off before the first invocation */
} sgh_edges_t;

/* An empty log over the caller's buffers (sets *n_out to 0). */
sgh_edges_t sgh_edges(uint32_t max_out, uint32_t *out_index, uint8_t *out_bits, uint32_t *n_out);
/* Records bits at invocation n if they differ from the last; SGH_OUT_FULL when out of room. */
int32_t sgh_record(sgh_edges_t *log, uint32_t n, uint8_t bits);
/* The input events must come in invocation order. */
bool sgh_events_sorted(uint32_t n_events, const uint32_t *event_index);

#endif
