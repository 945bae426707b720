/*
 * bench_table.c - the single shaper table over the bench link: staged upload, verification
 * (the generator's acceptance rule, shape and CRC) in the main loop, the O(1) swap handed to
 * the tick ISR, and the read-back of the active table. Its own file because it is the one
 * place that decides which table the core may run, and the EEPROM store (bench_store.c)
 * and the schedule (bench_schedule.c) reuse its acceptance rule.
 */
#include "bench_internal.h"

uint32_t bench_table_ticks[2][SG_TABLE_CAPACITY];
sg_table_t bench_table_desc[2];
int8_t bench_active_buf = -1;
uint8_t bench_table_flags;
static uint16_t stage_count;
static uint16_t stage_filled;
static uint16_t stage_crc;
static bool stage_open;

void bench_table_init(void)
{
    bench_active_buf = -1;
    stage_open = false;
    bench_table_flags = 0u;
}

static const sg_table_t *stage_desc(void)
{
    return &bench_table_desc[(bench_active_buf == 0) ? 1 : 0];
}

static uint32_t *stage_ticks(void)
{
    return bench_table_ticks[(bench_active_buf == 0) ? 1 : 0];
}

/* The generator's acceptance rule (sg_table_acceptable) with the minimum safe hold it
 * computes on the way, so that a commit computes the O(n^2) hold once before verifying. */
bool bench_table_accepted(const uint32_t *t, uint16_t n, uint32_t *hold)
{
    if (!sg_table_valid(t, n)) {
        return false;
    }
    *hold = sg_table_min_safe_hold(t, n);
    return *hold <= SG_MAX_SPAN_TICKS - t[n - 1u];
}

void bench_cmd_upload_begin(const uint8_t *arg, uint8_t n)
{
    uint8_t result = R_OK;
    if (n != 4u) {
        result = R_BAD_LENGTH;
    } else if (bench_get_u16(arg) == 0u) {
        result = R_BAD_ARGUMENT;
    } else if (bench_get_u16(arg) > SG_TABLE_CAPACITY) {
        result = R_TOO_LONG;
    } else {
        stage_count = bench_get_u16(arg);
        stage_crc = bench_get_u16(arg + 2);
        stage_filled = 0u;
        stage_open = true;
    }
    bench_send_reply(bench_put_u16(bench_reply_begin(OP_UPLOAD_BEGIN, result), SG_TABLE_CAPACITY));
}

void bench_cmd_upload_chunk(const uint8_t *arg, uint8_t n)
{
    uint8_t result = R_OK;
    uint16_t index, k, i;
    uint32_t *dst = stage_ticks();
    if ((n < 6u) || (((uint8_t)(n - 2u) & 3u) != 0u)) {
        result = R_BAD_LENGTH;
    } else if (!stage_open || (bench_get_u16(arg) != stage_filled)) {
        result = R_BAD_OFFSET;
    } else {
        index = bench_get_u16(arg);
        k = (uint16_t)((uint8_t)(n - 2u) >> 2);
        if ((uint16_t)(index + k) > stage_count) {
            result = R_BAD_ARGUMENT;
        } else {
            for (i = 0u; i < k; i++) {
                dst[index + i] = bench_get_u32(arg + 2u + 4u * i);
            }
            stage_filled = (uint16_t)(index + k);
        }
    }
    bench_send_reply(bench_put_u16(bench_reply_begin(OP_UPLOAD_CHUNK, result), stage_filled));
}

void bench_cmd_commit(sg_core_t *core)
{
    uint8_t result = R_OK;
    uint32_t *ticks = stage_ticks();
    sg_table_t *desc = (sg_table_t *)stage_desc();
    uint32_t hold = 0u;
    if (!stage_open || (stage_filled != stage_count)) {
        result = R_INCOMPLETE;
    } else if (sg_table_crc(ticks, stage_count) != stage_crc) {
        result = R_CRC_MISMATCH;
    } else if (!bench_table_accepted(ticks, stage_count, &hold)) {
        result = R_INVALID_TABLE;
    }
    if (result != R_OK) {
        bench_send_reply(bench_reply_begin(OP_COMMIT, result));
        return;
    }
    desc->toggle_ticks = ticks;
    desc->count = stage_count;
    desc->crc = stage_crc;
    desc->min_safe_hold_ticks = hold;
    /* Shape and CRC of the finished descriptor, here in the main loop (O(n)): the swap the
     * tick ISR makes is O(1) and accepts only this verified candidate. */
    if (!sg_core_verify_table(core, desc)) {
        bench_send_reply(bench_reply_begin(OP_COMMIT, R_INVALID_TABLE));
        return;
    }
    bench_mbox_table = desc;
    bench_post(OP_COMMIT, REQ_COMMIT);
}

void bench_cmd_table_crc(const sg_core_t *core)
{
    const sg_table_t *t = core->table;
    uint8_t pos = bench_reply_begin(OP_TABLE_CRC, R_OK);
    pos = bench_put_u16(pos, t->count);
    pos = bench_put_u16(pos, t->crc);
    pos = bench_put_u16(pos, sg_table_crc(t->toggle_ticks, t->count));   /* what is in memory now */
    pos = bench_put_u8(pos, bench_link_flags());
    bench_send_reply(pos);
}

void bench_cmd_table_read(const sg_core_t *core, const uint8_t *arg, uint8_t n)
{
    const sg_table_t *t = core->table;
    uint16_t index, k = 0u, i;
    uint8_t pos;
    if (n != 2u) {
        bench_send_reply(bench_reply_begin(OP_TABLE_READ, R_BAD_LENGTH));
        return;
    }
    index = bench_get_u16(arg);
    if (index < t->count) {
        k = (uint16_t)(t->count - index);
        k = (k > TABLE_CHUNK) ? (uint16_t)TABLE_CHUNK : k;
    }
    pos = bench_reply_begin(OP_TABLE_READ, (index <= t->count) ? (uint8_t)R_OK : (uint8_t)R_BAD_ARGUMENT);
    pos = bench_put_u16(pos, index);
    pos = bench_put_u8(pos, (uint8_t)k);
    for (i = 0u; i < k; i++) {
        pos = bench_put_u32(pos, t->toggle_ticks[index + i]);
    }
    bench_send_reply(pos);
}

/* The tick ISR answered the REQ_COMMIT that bench_cmd_commit posted: store the table, reply. */
void bench_finish_commit(uint8_t result)
{
    uint8_t pos;
    const sg_table_t *t = bench_mbox_table;
    if (result == R_OK) {
        bench_active_buf = (int8_t)((t == &bench_table_desc[0]) ? 0 : 1);
        stage_open = false;
        bench_table_flags = BENCH_FLAG_TABLE_STORED;
        bench_store_table(t);
        if ((bench_table_flags & BENCH_FLAG_TABLE_STORED) == 0u) {
            result = R_STORE_FAILED;
        }
    }
    pos = bench_reply_begin(OP_COMMIT, result);
    pos = bench_put_u16(pos, t->count);
    pos = bench_put_u16(pos, t->crc);
    pos = bench_put_u32(pos, t->min_safe_hold_ticks);
    bench_send_reply(pos);
}
