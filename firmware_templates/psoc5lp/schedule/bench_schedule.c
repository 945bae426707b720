/*
 * bench_schedule.c - hoist-length schedules over the bench link (protocol 1.2, opcodes
 * 0x40-0x46): staged upload table after table, the whole-schedule check and CRC, the commit
 * that sg_schedule_poll() adopts at a standstill, read-back, and the schedule part of status.
 * Rendered only into trees with a schedule; its rules are also the ones a stored schedule
 * is held to at start-up (bench_store.c), so they live here once.
 */
#include "bench_internal.h"

#if !defined(BENCH_SCHEDULE)
#error "bench_schedule.c belongs to a tree rendered with a hoist-length schedule (bench_version.h)"
#endif

sg_schedule_t *bench_schedule;      /* main.c's (main loop only); NULL: none */
bench_sched_t bench_sched_buf[2];
int8_t bench_sched_active = -1;  /* -1: the compiled-in schedule's tables are in use */
static uint16_t sched_compiled_crc;
uint8_t bench_sched_source;      /* 0 compiled-in, 1 stored (EEPROM), 2 RAM (store failed) */
/* Staging (the buffer that is not bench_sched_active). */
static bool sstage_open;
static uint8_t sstage_n;          /* tables announced */
static uint8_t sstage_tables;     /* tables opened so far; the last one receives chunks */
static uint16_t sstage_total;     /* instants announced */
static uint16_t sstage_used;      /* instants allocated so far */
static uint16_t sstage_filled;    /* instants of the current table so far */
static uint16_t sstage_crc;
static uint32_t sstage_lo[SG_SCHEDULE_MAX_TABLES];
static uint32_t sstage_hi[SG_SCHEDULE_MAX_TABLES];

static bench_sched_t *sched_stage_buf(void)
{
    return &bench_sched_buf[(bench_sched_active == 0) ? 1 : 0];
}

static uint16_t crc_u16(uint16_t crc, uint16_t v)
{
    crc = sg_crc16_update(crc, (uint8_t)(v & 0xFFu));
    return sg_crc16_update(crc, (uint8_t)(v >> 8));
}

static uint16_t crc_u32(uint16_t crc, uint32_t v)
{
    crc = crc_u16(crc, (uint16_t)(v & 0xFFFFu));
    return crc_u16(crc, (uint16_t)(v >> 16));
}

/* Table i's hoisting-length range in mm (the fallback, i = 0: 0, 0). */
uint32_t bench_sched_lo(const sg_schedule_config_t *cfg, uint8_t i)
{
    return (i == 0u) ? 0u : cfg->bounds_mm[i - 1u];
}

uint32_t bench_sched_hi(const sg_schedule_config_t *cfg, uint8_t i)
{
    return (i == 0u) ? 0u : cfg->bounds_mm[i];
}

/* CRC-16/CCITT-FALSE of a whole schedule: tables u8, then per table (fallback first) lo u32,
 * hi u32, count u16, instants u32 (docs/protocol.md; shapegen.bench.protocol.schedule_crc). */
uint16_t bench_sched_crc_of(const sg_schedule_config_t *cfg)
{
    uint16_t crc = sg_crc16_update(0xFFFFu, (uint8_t)(cfg->segments + 1u));
    uint8_t i;
    uint16_t k;
    for (i = 0u; i <= cfg->segments; i++) {
        const sg_table_t *t = cfg->tables[i];
        crc = crc_u32(crc, bench_sched_lo(cfg, i));
        crc = crc_u32(crc, bench_sched_hi(cfg, i));
        crc = crc_u16(crc, t->count);
        for (k = 0u; k < t->count; k++) {
            crc = crc_u32(crc, t->toggle_ticks[k]);
        }
    }
    return crc;
}

void bench_link_attach_schedule(sg_schedule_t *schedule)
{
    bench_schedule = schedule;
    bench_sched_active = -1;
    bench_sched_source = 0u;
    sstage_open = false;
    sched_compiled_crc = (schedule != 0) ? bench_sched_crc_of(sg_schedule_config(schedule)) : 0u;
}

/* Points the configuration of buffer b at its own tables and boundaries. */
void bench_sched_link(bench_sched_t *b, uint32_t max_age_ticks)
{
    uint8_t i;
    for (i = 0u; i < b->n_tables; i++) {
        b->table_list[i] = &b->tables[i];
    }
    b->cfg.tables = b->table_list;
    b->cfg.bounds_mm = b->bounds_mm;
    b->cfg.segments = (uint8_t)(b->n_tables - 1u);
    b->cfg.max_age_ticks = max_age_ticks;
}

/* Every rule a schedule must pass before it may be staged - uploaded or read from the
 * EEPROM: tables 2..SG_SCHEDULE_MAX_TABLES holding at most the pool; per table its CRC and
 * the generator's acceptance rule (sg_table_acceptable); the fallback's range 0, 0 and the
 * segments' ranges contiguous and increasing within the encoder frame. The minimum safe
 * holds are computed on the way and the boundaries filled in. Returns R_OK or the refusal,
 * *bad = the table it concerns (SCHED_NO_TABLE: the whole schedule). */
uint8_t bench_sched_check(bench_sched_t *b, const uint32_t *lo, const uint32_t *hi, uint8_t *bad)
{
    uint8_t i;
    uint32_t hold = 0u;
    uint16_t used = 0u;
    *bad = SCHED_NO_TABLE;
    if ((b->n_tables < 2u) || (b->n_tables > SG_SCHEDULE_MAX_TABLES)) {
        return R_TOO_MANY_TABLES;
    }
    for (i = 0u; i < b->n_tables; i++) {
        sg_table_t *t = &b->tables[i];
        *bad = i;
        if ((t->count == 0u) || (t->count > SG_TABLE_CAPACITY)
            || (t->count > (uint16_t)(BENCH_SCHED_POOL - used))) {
            return R_POOL_FULL;
        }
        t->toggle_ticks = &b->ticks[used];
        used = (uint16_t)(used + t->count);
        if (sg_table_crc(t->toggle_ticks, t->count) != t->crc) {
            return R_CRC_MISMATCH;
        }
        if (!bench_table_accepted(t->toggle_ticks, t->count, &hold)) {
            return R_INVALID_TABLE;
        }
        t->min_safe_hold_ticks = hold;
        if ((i == 0u) ? ((lo[0] != 0u) || (hi[0] != 0u))
                      : ((lo[i] >= hi[i]) || (hi[i] > 0x00FFFFFFu)
                         || ((i > 1u) && (lo[i] != hi[i - 1u])))) {
            return R_BAD_BOUNDS;      /* a gap, an overlap, an empty or reversed segment */
        }
        if (i > 0u) {
            b->bounds_mm[i - 1u] = lo[i];
            b->bounds_mm[i] = hi[i];
        }
    }
    *bad = SCHED_NO_TABLE;
    b->used = used;
    return R_OK;
}

void bench_cmd_sched_info(void)
{
    uint8_t pos = bench_reply_begin(OP_SCHED_INFO, R_OK);
    const sg_schedule_config_t *cfg = (bench_schedule != 0) ? sg_schedule_config(bench_schedule) : 0;
    pos = bench_put_u8(pos, (bench_schedule != 0) ? (uint8_t)SG_SCHEDULE_MAX_TABLES : 0u);
    pos = bench_put_u16(pos, (bench_schedule != 0) ? (uint16_t)BENCH_SCHED_POOL : 0u);
    pos = bench_put_u8(pos, (cfg != 0) ? (uint8_t)(cfg->segments + 1u) : 0u);
    pos = bench_put_u16(pos, (cfg == 0) ? 0u : ((bench_sched_active < 0) ? sched_compiled_crc
                                                              : bench_sched_buf[bench_sched_active].crc));
    pos = bench_put_u16(pos, (cfg != 0) ? bench_sched_crc_of(cfg) : 0u);    /* over the tables in memory now */
    pos = bench_put_u8(pos, bench_sched_source);
    pos = bench_put_u8(pos, ((bench_schedule != 0) && (sg_schedule_selected(bench_schedule) == SG_SCHEDULE_SUSPENDED))
                      ? 1u : 0u);
    pos = bench_put_u32(pos, (cfg != 0) ? cfg->max_age_ticks : 0u);
    bench_send_reply(pos);
}

void bench_cmd_sched_begin(const uint8_t *arg, uint8_t n)
{
    uint8_t result = R_OK;
    if (n != 5u) {
        result = R_BAD_LENGTH;
    } else if (bench_schedule == 0) {
        result = R_NO_SCHEDULE;
    } else if (arg[0] < 2u) {
        result = R_BAD_ARGUMENT;
    } else if (arg[0] > SG_SCHEDULE_MAX_TABLES) {
        result = R_TOO_MANY_TABLES;
    } else if ((bench_get_u16(arg + 3) == 0u) || (bench_get_u16(arg + 3) > BENCH_SCHED_POOL)) {
        result = (bench_get_u16(arg + 3) == 0u) ? (uint8_t)R_BAD_ARGUMENT : (uint8_t)R_POOL_FULL;
    } else {
        sstage_n = arg[0];
        sstage_crc = bench_get_u16(arg + 1);
        sstage_total = bench_get_u16(arg + 3);
        sstage_tables = 0u;
        sstage_used = 0u;
        sstage_filled = 0u;
        sstage_open = true;
        sched_stage_buf()->n_tables = 0u;
    }
    {
        uint8_t pos = bench_reply_begin(OP_SCHED_BEGIN, result);
        pos = bench_put_u8(pos, (bench_schedule != 0) ? (uint8_t)SG_SCHEDULE_MAX_TABLES : 0u);
        bench_send_reply(bench_put_u16(pos, (bench_schedule != 0) ? (uint16_t)BENCH_SCHED_POOL : 0u));
    }
}

void bench_cmd_sched_table(const uint8_t *arg, uint8_t n)
{
    uint8_t result = R_OK;
    bench_sched_t *b = sched_stage_buf();
    if (n != 13u) {
        result = R_BAD_LENGTH;
    } else if (!sstage_open || (arg[0] != sstage_tables)) {
        result = R_BAD_OFFSET;       /* tables in order, fallback first */
    } else if (arg[0] >= sstage_n) {
        result = R_BAD_ARGUMENT;
    } else if ((sstage_tables > 0u) && (sstage_filled != b->tables[sstage_tables - 1u].count)) {
        result = R_INCOMPLETE;       /* the previous table is not complete */
    } else if (bench_get_u16(arg + 1) == 0u) {
        result = R_BAD_ARGUMENT;
    } else if (bench_get_u16(arg + 1) > SG_TABLE_CAPACITY) {
        result = R_TOO_LONG;
    } else if (bench_get_u16(arg + 1) > (uint16_t)(sstage_total - sstage_used)) {
        result = R_POOL_FULL;        /* more than announced (itself within the pool) */
    } else {
        sg_table_t *t = &b->tables[arg[0]];
        t->toggle_ticks = &b->ticks[sstage_used];
        t->count = bench_get_u16(arg + 1);
        t->crc = bench_get_u16(arg + 3);
        t->min_safe_hold_ticks = 0u;
        sstage_lo[arg[0]] = bench_get_u32(arg + 5);
        sstage_hi[arg[0]] = bench_get_u32(arg + 9);
        sstage_used = (uint16_t)(sstage_used + t->count);
        sstage_filled = 0u;
        sstage_tables = (uint8_t)(sstage_tables + 1u);
        b->n_tables = sstage_tables;
    }
    bench_send_reply(bench_put_u16(bench_reply_begin(OP_SCHED_TABLE, result), sstage_used));
}

void bench_cmd_sched_chunk(const uint8_t *arg, uint8_t n)
{
    uint8_t result = R_OK;
    bench_sched_t *b = sched_stage_buf();
    uint16_t index, k, i, count = 0u;
    uint32_t *dst = 0;
    if (sstage_open && (sstage_tables > 0u)) {
        count = b->tables[sstage_tables - 1u].count;
        dst = &b->ticks[sstage_used - count];
    }
    if ((n < 6u) || (((uint8_t)(n - 2u) & 3u) != 0u)) {
        result = R_BAD_LENGTH;
    } else if ((dst == 0) || (bench_get_u16(arg) != sstage_filled)) {
        result = R_BAD_OFFSET;
    } else {
        index = bench_get_u16(arg);
        k = (uint16_t)((uint8_t)(n - 2u) >> 2);
        if ((uint16_t)(index + k) > count) {
            result = R_BAD_ARGUMENT;
        } else {
            for (i = 0u; i < k; i++) {
                dst[index + i] = bench_get_u32(arg + 2u + 4u * i);
            }
            sstage_filled = (uint16_t)(index + k);
        }
    }
    bench_send_reply(bench_put_u16(bench_reply_begin(OP_SCHED_CHUNK, result), sstage_filled));
}

/* table: the one a refusal concerns (SCHED_NO_TABLE: none); b: the committed schedule. */
static void sched_commit_reply(uint8_t result, uint8_t table, const bench_sched_t *b)
{
    uint8_t pos = bench_reply_begin(OP_SCHED_COMMIT, result);
    pos = bench_put_u8(pos, table);
    pos = bench_put_u8(pos, (b != 0) ? b->n_tables : 0u);
    pos = bench_put_u16(pos, (b != 0) ? b->crc : 0u);
    bench_send_reply(bench_put_u16(pos, (b != 0) ? b->used : 0u));
}

/* The first table of the staged schedule that has not fully arrived (SCHED_NO_TABLE: all
 * announced tables have; nothing staged is SCHED_NO_TABLE too, with !sstage_open). */
static uint8_t sched_missing(const bench_sched_t *b)
{
    if (sstage_open && (sstage_tables > 0u)
        && (sstage_filled != b->tables[sstage_tables - 1u].count)) {
        return (uint8_t)(sstage_tables - 1u);
    }
    return (sstage_open && (sstage_tables < sstage_n)) ? sstage_tables : (uint8_t)SCHED_NO_TABLE;
}

void bench_cmd_sched_commit(void)
{
    bench_sched_t *b = sched_stage_buf();
    uint8_t bad = SCHED_NO_TABLE;
    uint8_t result;
    if (bench_schedule == 0) {
        sched_commit_reply(R_NO_SCHEDULE, SCHED_NO_TABLE, 0);
        return;
    }
    bad = sched_missing(b);
    if (!sstage_open || (bad != SCHED_NO_TABLE) || (sstage_used != sstage_total)) {
        /* nothing is committed from a partial upload: name the first table still missing */
        sched_commit_reply(R_INCOMPLETE, bad, 0);
        return;
    }
    result = bench_sched_check(b, sstage_lo, sstage_hi, &bad);
    if (result == R_OK) {
        bench_sched_link(b, sg_schedule_config(bench_schedule)->max_age_ticks);
        b->crc = bench_sched_crc_of(&b->cfg);
        if (b->crc != sstage_crc) {
            result = R_CRC_MISMATCH;      /* the whole schedule's CRC, every table's being right */
        } else if (!sg_schedule_stage(bench_schedule, &b->cfg)) {
            result = R_INVALID_TABLE;
        }
    }
    if (result != R_OK) {
        sched_commit_reply(result, bad, 0);
        return;
    }
    /* sg_schedule_poll() (the rest of this main-loop pass) adopts it at a standstill or
     * refuses it; bench_link_poll() answers then. */
    bench_pending_op = OP_SCHED_COMMIT;
}

void bench_cmd_sched_read(const uint8_t *arg, uint8_t n)
{
    const sg_schedule_config_t *cfg = (bench_schedule != 0) ? sg_schedule_config(bench_schedule) : 0;
    const sg_table_t *t;
    uint16_t index, k = 0u, i;
    uint8_t pos;
    if (n != 3u) {
        bench_send_reply(bench_reply_begin(OP_SCHED_READ, R_BAD_LENGTH));
        return;
    }
    if (cfg == 0) {
        bench_send_reply(bench_reply_begin(OP_SCHED_READ, R_NO_SCHEDULE));
        return;
    }
    if (arg[0] > cfg->segments) {
        bench_send_reply(bench_reply_begin(OP_SCHED_READ, R_BAD_ARGUMENT));
        return;
    }
    t = cfg->tables[arg[0]];
    index = bench_get_u16(arg + 1);
    if (index < t->count) {
        k = (uint16_t)(t->count - index);
        k = (k > SCHED_READ_CHUNK) ? (uint16_t)SCHED_READ_CHUNK : k;
    }
    pos = bench_reply_begin(OP_SCHED_READ, (index <= t->count) ? (uint8_t)R_OK : (uint8_t)R_BAD_ARGUMENT);
    pos = bench_put_u8(pos, arg[0]);
    pos = bench_put_u32(pos, bench_sched_lo(cfg, arg[0]));
    pos = bench_put_u32(pos, bench_sched_hi(cfg, arg[0]));
    pos = bench_put_u16(pos, t->count);
    pos = bench_put_u16(pos, t->crc);
    pos = bench_put_u16(pos, sg_table_crc(t->toggle_ticks, t->count));   /* what is in memory now */
    pos = bench_put_u32(pos, t->min_safe_hold_ticks);
    pos = bench_put_u16(pos, index);
    pos = bench_put_u8(pos, (uint8_t)k);
    for (i = 0u; i < k; i++) {
        pos = bench_put_u32(pos, t->toggle_ticks[index + i]);
    }
    bench_send_reply(pos);
}

/* sg_schedule_poll() decided on the staged schedule: answer the commit. */
bool bench_finish_sched_commit(void)
{
    const uint8_t st = sg_schedule_stage_state(bench_schedule);
    uint8_t result = R_NOT_IDLE;
    bench_sched_t *b = sched_stage_buf();
    if (st == SG_STAGE_PENDING) {
        return false;
    }
    bench_pending_op = 0u;
    if (st == SG_STAGE_ADOPTED) {
        bench_sched_active = (int8_t)((b == &bench_sched_buf[0]) ? 0 : 1);
        sstage_open = false;
        bench_table_flags = BENCH_FLAG_TABLE_STORED;
        bench_store_schedule(b);
        result = R_OK;
        bench_sched_source = 1u;
        if ((bench_table_flags & BENCH_FLAG_TABLE_STORED) == 0u) {
            result = R_STORE_FAILED;   /* in use from RAM; the stored one is unchanged */
            bench_sched_source = 2u;
        }
    }
    sched_commit_reply(result, SCHED_NO_TABLE, b);
    return true;
}

/* Status: the latched (or next) segment, the tables, the last hoist reading. */
uint8_t bench_put_sched_status(uint8_t pos, uint32_t now)
{
    const sg_schedule_config_t *cfg = (bench_schedule != 0) ? sg_schedule_config(bench_schedule) : 0;
    uint8_t f;
    if (cfg == 0) {
        pos = bench_put_u8(pos, 0xFFu);
        pos = bench_put_u8(pos, 0u);
        pos = bench_put_u32(pos, 0u);
        return bench_put_u8(pos, 0u);
    }
    f = (uint8_t)((sg_schedule_hoist_valid(bench_schedule) ? 1u : 0u)
                  | (sg_schedule_hoist_fresh(bench_schedule, now) ? 2u : 0u));
    pos = bench_put_u8(pos, sg_schedule_selected(bench_schedule));
    pos = bench_put_u8(pos, (uint8_t)(cfg->segments + 1u));
    pos = bench_put_u32(pos, sg_schedule_hoist_mm(bench_schedule));
    return bench_put_u8(pos, f);
}
