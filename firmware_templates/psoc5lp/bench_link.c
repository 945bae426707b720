/*
 * bench_link.c - the bench serial link, controller side (protocol v1, docs/protocol.md).
 *
 * Block: LEN SEQ PAYLOAD CRC16(hi,lo) SYNC, LEN = whole block (5..64), SEQ = 0x10 | seq,
 * CRC-16/CCITT-FALSE over LEN SEQ PAYLOAD, SYNC = 0x7E (Klipper's MCU framing).
 * See bench_link.h for the split between the UART ISR, the main loop and the tick ISR.
 */
#include "bench_link.h"

#include "project.h"       /* PSoC component APIs: UART, EEPROM (host: the host stubs) */
#include "shaper_table.h"  /* SG_TICK_US */
#include "bench_version.h" /* BENCH_FW_MAJOR/MINOR/PATCH, BENCH_FW_NAME: rendered */

/* ---- component API names from the instance names ----------------------------------- */
#define BENCH_CAT_(a, b) a##_##b
#define BENCH_CAT(a, b) BENCH_CAT_(a, b)
#define BENCH_UART(fn) BENCH_CAT(BENCH_UART_INSTANCE, fn)
#define BENCH_EEPROM(fn) BENCH_CAT(BENCH_EEPROM_INSTANCE, fn)

#ifndef BENCH_TICK_US
#ifdef SG_TICK_US
#define BENCH_TICK_US SG_TICK_US
#else
#error "bench_link.c: the tick period (SG_TICK_US in shaper_table.h) is not defined"
#endif
#endif

#define BENCH_SYNC 0x7Eu
#define BENCH_SEQ_MARK 0x10u
#define BENCH_MIN_BLOCK 5u
#define BENCH_RESPONSE 0x80u
#define BENCH_NAK 0xFFu
#define BENCH_EEPROM_ROW_SIZE 16u

enum {
    OP_IDENTIFY = 0x01, OP_STATUS = 0x02,
    OP_UPLOAD_BEGIN = 0x10, OP_UPLOAD_CHUNK = 0x11, OP_COMMIT = 0x12, OP_TABLE_CRC = 0x13,
    OP_TABLE_READ = 0x14,
    OP_ARM = 0x20, OP_PRESS = 0x21, OP_RELEASE = 0x22, OP_ABORT = 0x23,
    OP_TRACE_INFO = 0x30, OP_TRACE_READ = 0x31,
    OP_SCHED_INFO = 0x40, OP_SCHED_BEGIN = 0x41, OP_SCHED_TABLE = 0x43, OP_SCHED_CHUNK = 0x44,
    OP_SCHED_COMMIT = 0x45, OP_SCHED_READ = 0x46
};

enum {
    R_OK = 0, R_UNKNOWN_OPCODE = 1, R_BAD_LENGTH = 2, R_BAD_ARGUMENT = 3, R_TOO_LONG = 4,
    R_BAD_OFFSET = 5, R_INCOMPLETE = 6, R_CRC_MISMATCH = 7, R_INVALID_TABLE = 8,
    R_NOT_IDLE = 9, R_NOT_ARMED = 10, R_JOYSTICK_ACTIVE = 11, R_LOCKED_OUT = 12,
    R_STORE_FAILED = 13, R_BAD_BOUNDS = 14, R_TOO_MANY_TABLES = 15, R_NO_SCHEDULE = 16,
    R_POOL_FULL = 17
};

enum { NAK_FRAME = 1, NAK_SEQUENCE = 2, NAK_REUSED = 3 };

/* Requests the main loop hands to the tick ISR (one at a time). */
enum { REQ_NONE = 0, REQ_SNAPSHOT, REQ_COMMIT, REQ_ARM, REQ_DISARM, REQ_PRESS_FWD,
       REQ_PRESS_REV, REQ_RELEASE, REQ_ABORT };

#define TRACE_CHUNK 10u
#define TABLE_CHUNK 13u
#define SCHED_READ_CHUNK 8u
#define SCHED_NO_TABLE 0xFFu       /* a schedule refusal that is not one table's */

/* ---- state ------------------------------------------------------------------------- */

/* Receiver (main loop only). */
static uint8_t rx_block[BENCH_MAX_BLOCK];
static uint8_t rx_len;            /* bytes of the current block so far; 0 = between blocks */
static bool rx_hunting;           /* after an error: skip to the next SYNC */
static uint32_t rx_last_tick;
static uint8_t expected_seq;
static bool nak_sent;             /* one NAK per error burst */
static uint16_t frame_errors;
static uint16_t rx_overflows;
static bool rx_overflow_flag;

/* The last reply, re-sent unchanged for a duplicate of its command. */
static uint8_t tx_block[BENCH_MAX_BLOCK];
static uint8_t tx_len;
static bool reply_cached;

/* The block of the last command executed (a retransmission repeats it byte for byte). */
static uint8_t last_cmd[BENCH_MAX_BLOCK];
static uint8_t last_cmd_len;

/* A command waiting for the tick ISR. */
static uint8_t pending_op;        /* 0 = none */

/* Tables: the compiled-in one (const, in flash) plus two RAM buffers; the one that is not
 * active receives uploads. */
static uint32_t table_ticks[2][SG_TABLE_CAPACITY];
static sg_table_t table_desc[2];
static int8_t active_buf = -1;    /* -1: the compiled-in table is active */
static uint16_t stage_count;
static uint16_t stage_filled;
static uint16_t stage_crc;
static bool stage_open;
static uint8_t table_flags;       /* BENCH_FLAG_TABLE_* and STORE_CORRUPT */

#if defined(BENCH_SCHEDULE)
/* A schedule held in RAM: its instants (table after table), its tables, its boundaries, the
 * configuration sg_schedule_stage() takes. Two of them: the one in use (or none: the
 * compiled-in schedule) and the one that receives uploads. */
typedef struct {
    uint32_t ticks[BENCH_SCHED_POOL];
    sg_table_t tables[SG_SCHEDULE_MAX_TABLES];
    const sg_table_t *table_list[SG_SCHEDULE_MAX_TABLES];
    uint32_t bounds_mm[SG_SCHEDULE_MAX_TABLES];
    sg_schedule_config_t cfg;
    uint16_t crc;                 /* of the whole schedule (sched_crc_of) */
    uint16_t used;                /* instants in ticks[] */
    uint8_t n_tables;             /* the fallback included */
} bench_sched_t;

static sg_schedule_t *sched;      /* main.c's (main loop only); NULL: none */
static bench_sched_t sched_buf[2];
static int8_t sched_active = -1;  /* -1: the compiled-in schedule's tables are in use */
static uint16_t sched_compiled_crc;
static uint8_t sched_source;      /* 0 compiled-in, 1 stored (EEPROM), 2 RAM (store failed) */
/* Staging (the buffer that is not sched_active). */
static bool sstage_open;
static uint8_t sstage_n;          /* tables announced */
static uint8_t sstage_tables;     /* tables opened so far; the last one receives chunks */
static uint16_t sstage_total;     /* instants announced */
static uint16_t sstage_used;      /* instants allocated so far */
static uint16_t sstage_filled;    /* instants of the current table so far */
static uint16_t sstage_crc;
static uint32_t sstage_lo[SG_SCHEDULE_MAX_TABLES];
static uint32_t sstage_hi[SG_SCHEDULE_MAX_TABLES];
#endif

/* Mailbox main loop -> tick ISR. The main loop writes the arguments, then req; the ISR
 * executes and sets done; the main loop reads the result and clears req, then done. */
static volatile uint8_t mbox_req;
static volatile uint8_t mbox_done;
static volatile uint8_t mbox_result;
static const sg_table_t *volatile mbox_table;

/* Bench stand-ins for the joystick and the arm switch: written by the tick ISR only. */
static volatile bool bench_fwd;
static volatile bool bench_rev;
static volatile bool armed;

/* Status snapshot, taken by the tick ISR on REQ_SNAPSHOT. */
static volatile struct {
    uint8_t state;
    uint8_t outputs;
    uint32_t now;
    uint32_t learned_hold;
    uint16_t maneuvers_learned;
    uint32_t last_hold;
    uint32_t remaining;
} snap;

/* Trace ring of the last maneuver: written by the tick ISR, read by the main loop. */
typedef struct {
    uint32_t tick;   /* relative to the maneuver's press tick */
    uint8_t bits;    /* run | dir_fwd << 1 | dir_rev << 2 */
} bench_edge_t;
static volatile bench_edge_t trace[BENCH_TRACE_CAPACITY];
static volatile uint16_t trace_count;
static volatile uint16_t trace_dropped;
static volatile uint16_t trace_gen;
static volatile uint32_t trace_press_tick;
static volatile uint32_t trace_release_tick;
static volatile uint8_t trace_mflags;   /* bit0: pressed, bit1: release seen */
static uint8_t trace_prev_bits;
static uint8_t trace_prev_state;

/* ---- little helpers ---------------------------------------------------------------- */

static uint16_t crc16(const uint8_t *p, uint16_t n)
{
    uint16_t crc = 0xFFFFu;
    uint16_t i;
    for (i = 0u; i < n; i++) {
        crc = sg_crc16_update(crc, p[i]);
    }
    return crc;
}

static uint16_t get_u16(const uint8_t *p)
{
    return (uint16_t)((uint16_t)p[0] | (uint16_t)((uint16_t)p[1] << 8));
}

static uint32_t get_u32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

static const sg_table_t *stage_desc(void)
{
    return &table_desc[(active_buf == 0) ? 1 : 0];
}

static uint32_t *stage_ticks(void)
{
    return table_ticks[(active_buf == 0) ? 1 : 0];
}

/* The generator's acceptance rule (sg_table_acceptable) with the minimum safe hold it
 * computes on the way, so that a commit computes the O(n^2) hold once before verifying. */
static bool table_accepted(const uint32_t *t, uint16_t n, uint32_t *hold)
{
    if (!sg_table_valid(t, n)) {
        return false;
    }
    *hold = sg_table_min_safe_hold(t, n);
    return *hold <= SG_MAX_SPAN_TICKS - t[n - 1u];
}

/* ---- replies ----------------------------------------------------------------------- */

static uint8_t reply_begin(uint8_t op, uint8_t result)
{
    tx_block[2] = (uint8_t)(op | BENCH_RESPONSE);
    tx_block[3] = result;
    return 4u;
}

static uint8_t put_u8(uint8_t pos, uint8_t v)
{
    tx_block[pos] = v;
    return (uint8_t)(pos + 1u);
}

static uint8_t put_u16(uint8_t pos, uint16_t v)
{
    tx_block[pos] = (uint8_t)(v & 0xFFu);
    tx_block[pos + 1u] = (uint8_t)(v >> 8);
    return (uint8_t)(pos + 2u);
}

static uint8_t put_u32(uint8_t pos, uint32_t v)
{
    pos = put_u16(pos, (uint16_t)(v & 0xFFFFu));
    return put_u16(pos, (uint16_t)(v >> 16));
}

/* Frames tx_block[2 .. end) with the current expected sequence number and sends it. */
static void send_block(uint8_t end)
{
    uint16_t crc;
    tx_len = (uint8_t)(end + 3u);
    tx_block[0] = tx_len;
    tx_block[1] = (uint8_t)(BENCH_SEQ_MARK | expected_seq);
    crc = crc16(tx_block, end);
    tx_block[end] = (uint8_t)(crc >> 8);
    tx_block[end + 1u] = (uint8_t)(crc & 0xFFu);
    tx_block[end + 2u] = BENCH_SYNC;
    BENCH_UART(PutArray)(tx_block, tx_len);
}

static void send_reply(uint8_t end)
{
    send_block(end);
    reply_cached = true;
}

static void send_nak(uint8_t reason)
{
    /* A NAK is not cached: the cache keeps the last real reply for duplicates. */
    uint8_t saved[BENCH_MAX_BLOCK];
    uint8_t saved_len = tx_len;
    uint8_t i;
    for (i = 0u; i < saved_len; i++) {
        saved[i] = tx_block[i];
    }
    tx_block[2] = BENCH_NAK;
    tx_block[3] = reason;
    send_block(4u);
    for (i = 0u; i < saved_len; i++) {
        tx_block[i] = saved[i];
    }
    tx_len = saved_len;
    nak_sent = true;
}

/* ---- commands (main loop) ---------------------------------------------------------- */

static void post(uint8_t op, uint8_t req)
{
    pending_op = op;
    mbox_req = req;
}

static void cmd_identify(const sg_core_t *core)
{
    const char *name = BENCH_FW_NAME;
    uint8_t pos = reply_begin(OP_IDENTIFY, R_OK);
    pos = put_u8(pos, BENCH_PROTOCOL_MAJOR);
    pos = put_u8(pos, BENCH_PROTOCOL_MINOR);
    pos = put_u8(pos, BENCH_FW_MAJOR);
    pos = put_u8(pos, BENCH_FW_MINOR);
    pos = put_u8(pos, BENCH_FW_PATCH);
    pos = put_u32(pos, (uint32_t)BENCH_TICK_US);
    pos = put_u16(pos, SG_TABLE_CAPACITY);
    pos = put_u16(pos, BENCH_TRACE_CAPACITY);
    pos = put_u8(pos, BENCH_MAX_BLOCK);
    pos = put_u8(pos, bench_link_flags());
    /* core->table changes only by a REQ_COMMIT this loop posted: stable here. */
    pos = put_u16(pos, core->table->count);
    pos = put_u16(pos, core->table->crc);
    while ((*name != '\0') && (pos < (uint8_t)(BENCH_MAX_BLOCK - 3u))) {
        pos = put_u8(pos, (uint8_t)*name);
        name++;
    }
    send_reply(pos);
}

static void cmd_upload_begin(const uint8_t *arg, uint8_t n)
{
    uint8_t result = R_OK;
    if (n != 4u) {
        result = R_BAD_LENGTH;
    } else if (get_u16(arg) == 0u) {
        result = R_BAD_ARGUMENT;
    } else if (get_u16(arg) > SG_TABLE_CAPACITY) {
        result = R_TOO_LONG;
    } else {
        stage_count = get_u16(arg);
        stage_crc = get_u16(arg + 2);
        stage_filled = 0u;
        stage_open = true;
    }
    send_reply(put_u16(reply_begin(OP_UPLOAD_BEGIN, result), SG_TABLE_CAPACITY));
}

static void cmd_upload_chunk(const uint8_t *arg, uint8_t n)
{
    uint8_t result = R_OK;
    uint16_t index, k, i;
    uint32_t *dst = stage_ticks();
    if ((n < 6u) || (((uint8_t)(n - 2u) & 3u) != 0u)) {
        result = R_BAD_LENGTH;
    } else if (!stage_open || (get_u16(arg) != stage_filled)) {
        result = R_BAD_OFFSET;
    } else {
        index = get_u16(arg);
        k = (uint16_t)((uint8_t)(n - 2u) >> 2);
        if ((uint16_t)(index + k) > stage_count) {
            result = R_BAD_ARGUMENT;
        } else {
            for (i = 0u; i < k; i++) {
                dst[index + i] = get_u32(arg + 2u + 4u * i);
            }
            stage_filled = (uint16_t)(index + k);
        }
    }
    send_reply(put_u16(reply_begin(OP_UPLOAD_CHUNK, result), stage_filled));
}

static void cmd_commit(sg_core_t *core)
{
    uint8_t result = R_OK;
    uint32_t *ticks = stage_ticks();
    sg_table_t *desc = (sg_table_t *)stage_desc();
    uint32_t hold = 0u;
    if (!stage_open || (stage_filled != stage_count)) {
        result = R_INCOMPLETE;
    } else if (sg_table_crc(ticks, stage_count) != stage_crc) {
        result = R_CRC_MISMATCH;
    } else if (!table_accepted(ticks, stage_count, &hold)) {
        result = R_INVALID_TABLE;
    }
    if (result != R_OK) {
        send_reply(reply_begin(OP_COMMIT, result));
        return;
    }
    desc->toggle_ticks = ticks;
    desc->count = stage_count;
    desc->crc = stage_crc;
    desc->min_safe_hold_ticks = hold;
    /* Shape and CRC of the finished descriptor, here in the main loop (O(n)): the swap the
     * tick ISR makes is O(1) and accepts only this verified candidate. */
    if (!sg_core_verify_table(core, desc)) {
        send_reply(reply_begin(OP_COMMIT, R_INVALID_TABLE));
        return;
    }
    mbox_table = desc;
    post(OP_COMMIT, REQ_COMMIT);
}

static void cmd_table_crc(const sg_core_t *core)
{
    const sg_table_t *t = core->table;
    uint8_t pos = reply_begin(OP_TABLE_CRC, R_OK);
    pos = put_u16(pos, t->count);
    pos = put_u16(pos, t->crc);
    pos = put_u16(pos, sg_table_crc(t->toggle_ticks, t->count));   /* what is in memory now */
    pos = put_u8(pos, bench_link_flags());
    send_reply(pos);
}

static void cmd_table_read(const sg_core_t *core, const uint8_t *arg, uint8_t n)
{
    const sg_table_t *t = core->table;
    uint16_t index, k = 0u, i;
    uint8_t pos;
    if (n != 2u) {
        send_reply(reply_begin(OP_TABLE_READ, R_BAD_LENGTH));
        return;
    }
    index = get_u16(arg);
    if (index < t->count) {
        k = (uint16_t)(t->count - index);
        k = (k > TABLE_CHUNK) ? (uint16_t)TABLE_CHUNK : k;
    }
    pos = reply_begin(OP_TABLE_READ, (index <= t->count) ? (uint8_t)R_OK : (uint8_t)R_BAD_ARGUMENT);
    pos = put_u16(pos, index);
    pos = put_u8(pos, (uint8_t)k);
    for (i = 0u; i < k; i++) {
        pos = put_u32(pos, t->toggle_ticks[index + i]);
    }
    send_reply(pos);
}

static void cmd_trace_info(void)
{
    uint8_t pos = reply_begin(OP_TRACE_INFO, R_OK);
    uint16_t gen;
    uint16_t count, dropped;
    uint32_t press, release;
    uint8_t mflags;
    do {   /* a consistent view: the ISR may start a new maneuver meanwhile */
        gen = trace_gen;
        count = trace_count;
        dropped = trace_dropped;
        press = trace_press_tick;
        release = trace_release_tick;
        mflags = trace_mflags;
    } while (gen != trace_gen);
    pos = put_u16(pos, gen);
    pos = put_u16(pos, count);
    pos = put_u16(pos, dropped);
    pos = put_u32(pos, press);
    pos = put_u32(pos, release);
    pos = put_u8(pos, mflags);
    send_reply(pos);
}

static void cmd_trace_read(const uint8_t *arg, uint8_t n)
{
    uint16_t gen = trace_gen;
    uint16_t count = trace_count;   /* entries below count are complete (written first) */
    uint16_t index, k = 0u, i;
    uint8_t pos;
    if (n != 2u) {
        send_reply(reply_begin(OP_TRACE_READ, R_BAD_LENGTH));
        return;
    }
    index = get_u16(arg);
    if (index < count) {
        k = (uint16_t)(count - index);
        k = (k > TRACE_CHUNK) ? (uint16_t)TRACE_CHUNK : k;
    }
    pos = reply_begin(OP_TRACE_READ, (index <= count) ? (uint8_t)R_OK : (uint8_t)R_BAD_ARGUMENT);
    pos = put_u16(pos, gen);
    pos = put_u16(pos, index);
    pos = put_u8(pos, (uint8_t)k);
    for (i = 0u; i < k; i++) {
        pos = put_u32(pos, trace[index + i].tick);
        pos = put_u8(pos, trace[index + i].bits);
    }
    if (gen != trace_gen) {
        /* A new maneuver began while reading: report the new generation with no entries;
         * the host restarts the read. */
        pos = reply_begin(OP_TRACE_READ, R_OK);
        pos = put_u16(pos, trace_gen);
        pos = put_u16(pos, index);
        pos = put_u8(pos, 0u);
    }
    send_reply(pos);
}

#if defined(BENCH_SCHEDULE)
/* ---- hoist-length schedules: staged upload, commit, read-back ------------------------ */

static bench_sched_t *sched_stage_buf(void)
{
    return &sched_buf[(sched_active == 0) ? 1 : 0];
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
static uint32_t sched_lo(const sg_schedule_config_t *cfg, uint8_t i)
{
    return (i == 0u) ? 0u : cfg->bounds_mm[i - 1u];
}

static uint32_t sched_hi(const sg_schedule_config_t *cfg, uint8_t i)
{
    return (i == 0u) ? 0u : cfg->bounds_mm[i];
}

/* CRC-16/CCITT-FALSE of a whole schedule: tables u8, then per table (fallback first) lo u32,
 * hi u32, count u16, instants u32 (docs/protocol.md; shapegen.bench.protocol.schedule_crc). */
static uint16_t sched_crc_of(const sg_schedule_config_t *cfg)
{
    uint16_t crc = sg_crc16_update(0xFFFFu, (uint8_t)(cfg->segments + 1u));
    uint8_t i;
    uint16_t k;
    for (i = 0u; i <= cfg->segments; i++) {
        const sg_table_t *t = cfg->tables[i];
        crc = crc_u32(crc, sched_lo(cfg, i));
        crc = crc_u32(crc, sched_hi(cfg, i));
        crc = crc_u16(crc, t->count);
        for (k = 0u; k < t->count; k++) {
            crc = crc_u32(crc, t->toggle_ticks[k]);
        }
    }
    return crc;
}

void bench_link_attach_schedule(sg_schedule_t *schedule)
{
    sched = schedule;
    sched_active = -1;
    sched_source = 0u;
    sstage_open = false;
    sched_compiled_crc = (schedule != 0) ? sched_crc_of(sg_schedule_config(schedule)) : 0u;
}

/* Points the configuration of buffer b at its own tables and boundaries. */
static void sched_link(bench_sched_t *b, uint32_t max_age_ticks)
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
static uint8_t sched_check(bench_sched_t *b, const uint32_t *lo, const uint32_t *hi, uint8_t *bad)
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
        if (!table_accepted(t->toggle_ticks, t->count, &hold)) {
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

static void cmd_sched_info(void)
{
    uint8_t pos = reply_begin(OP_SCHED_INFO, R_OK);
    const sg_schedule_config_t *cfg = (sched != 0) ? sg_schedule_config(sched) : 0;
    pos = put_u8(pos, (sched != 0) ? (uint8_t)SG_SCHEDULE_MAX_TABLES : 0u);
    pos = put_u16(pos, (sched != 0) ? (uint16_t)BENCH_SCHED_POOL : 0u);
    pos = put_u8(pos, (cfg != 0) ? (uint8_t)(cfg->segments + 1u) : 0u);
    pos = put_u16(pos, (cfg == 0) ? 0u : ((sched_active < 0) ? sched_compiled_crc
                                                              : sched_buf[sched_active].crc));
    pos = put_u16(pos, (cfg != 0) ? sched_crc_of(cfg) : 0u);    /* over the tables in memory now */
    pos = put_u8(pos, sched_source);
    pos = put_u8(pos, ((sched != 0) && (sg_schedule_selected(sched) == SG_SCHEDULE_SUSPENDED))
                      ? 1u : 0u);
    pos = put_u32(pos, (cfg != 0) ? cfg->max_age_ticks : 0u);
    send_reply(pos);
}

static void cmd_sched_begin(const uint8_t *arg, uint8_t n)
{
    uint8_t result = R_OK;
    if (n != 5u) {
        result = R_BAD_LENGTH;
    } else if (sched == 0) {
        result = R_NO_SCHEDULE;
    } else if (arg[0] < 2u) {
        result = R_BAD_ARGUMENT;
    } else if (arg[0] > SG_SCHEDULE_MAX_TABLES) {
        result = R_TOO_MANY_TABLES;
    } else if ((get_u16(arg + 3) == 0u) || (get_u16(arg + 3) > BENCH_SCHED_POOL)) {
        result = (get_u16(arg + 3) == 0u) ? (uint8_t)R_BAD_ARGUMENT : (uint8_t)R_POOL_FULL;
    } else {
        sstage_n = arg[0];
        sstage_crc = get_u16(arg + 1);
        sstage_total = get_u16(arg + 3);
        sstage_tables = 0u;
        sstage_used = 0u;
        sstage_filled = 0u;
        sstage_open = true;
        sched_stage_buf()->n_tables = 0u;
    }
    {
        uint8_t pos = reply_begin(OP_SCHED_BEGIN, result);
        pos = put_u8(pos, (sched != 0) ? (uint8_t)SG_SCHEDULE_MAX_TABLES : 0u);
        send_reply(put_u16(pos, (sched != 0) ? (uint16_t)BENCH_SCHED_POOL : 0u));
    }
}

static void cmd_sched_table(const uint8_t *arg, uint8_t n)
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
    } else if (get_u16(arg + 1) == 0u) {
        result = R_BAD_ARGUMENT;
    } else if (get_u16(arg + 1) > SG_TABLE_CAPACITY) {
        result = R_TOO_LONG;
    } else if (get_u16(arg + 1) > (uint16_t)(sstage_total - sstage_used)) {
        result = R_POOL_FULL;        /* more than announced (itself within the pool) */
    } else {
        sg_table_t *t = &b->tables[arg[0]];
        t->toggle_ticks = &b->ticks[sstage_used];
        t->count = get_u16(arg + 1);
        t->crc = get_u16(arg + 3);
        t->min_safe_hold_ticks = 0u;
        sstage_lo[arg[0]] = get_u32(arg + 5);
        sstage_hi[arg[0]] = get_u32(arg + 9);
        sstage_used = (uint16_t)(sstage_used + t->count);
        sstage_filled = 0u;
        sstage_tables = (uint8_t)(sstage_tables + 1u);
        b->n_tables = sstage_tables;
    }
    send_reply(put_u16(reply_begin(OP_SCHED_TABLE, result), sstage_used));
}

static void cmd_sched_chunk(const uint8_t *arg, uint8_t n)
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
    } else if ((dst == 0) || (get_u16(arg) != sstage_filled)) {
        result = R_BAD_OFFSET;
    } else {
        index = get_u16(arg);
        k = (uint16_t)((uint8_t)(n - 2u) >> 2);
        if ((uint16_t)(index + k) > count) {
            result = R_BAD_ARGUMENT;
        } else {
            for (i = 0u; i < k; i++) {
                dst[index + i] = get_u32(arg + 2u + 4u * i);
            }
            sstage_filled = (uint16_t)(index + k);
        }
    }
    send_reply(put_u16(reply_begin(OP_SCHED_CHUNK, result), sstage_filled));
}

/* table: the one a refusal concerns (SCHED_NO_TABLE: none); b: the committed schedule. */
static void sched_commit_reply(uint8_t result, uint8_t table, const bench_sched_t *b)
{
    uint8_t pos = reply_begin(OP_SCHED_COMMIT, result);
    pos = put_u8(pos, table);
    pos = put_u8(pos, (b != 0) ? b->n_tables : 0u);
    pos = put_u16(pos, (b != 0) ? b->crc : 0u);
    send_reply(put_u16(pos, (b != 0) ? b->used : 0u));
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

static void cmd_sched_commit(void)
{
    bench_sched_t *b = sched_stage_buf();
    uint8_t bad = SCHED_NO_TABLE;
    uint8_t result;
    if (sched == 0) {
        sched_commit_reply(R_NO_SCHEDULE, SCHED_NO_TABLE, 0);
        return;
    }
    bad = sched_missing(b);
    if (!sstage_open || (bad != SCHED_NO_TABLE) || (sstage_used != sstage_total)) {
        /* nothing is committed from a partial upload: name the first table still missing */
        sched_commit_reply(R_INCOMPLETE, bad, 0);
        return;
    }
    result = sched_check(b, sstage_lo, sstage_hi, &bad);
    if (result == R_OK) {
        sched_link(b, sg_schedule_config(sched)->max_age_ticks);
        b->crc = sched_crc_of(&b->cfg);
        if (b->crc != sstage_crc) {
            result = R_CRC_MISMATCH;      /* the whole schedule's CRC, every table's being right */
        } else if (!sg_schedule_stage(sched, &b->cfg)) {
            result = R_INVALID_TABLE;
        }
    }
    if (result != R_OK) {
        sched_commit_reply(result, bad, 0);
        return;
    }
    /* sg_schedule_poll() (the rest of this main-loop pass) adopts it at a standstill or
     * refuses it; bench_link_poll() answers then. */
    pending_op = OP_SCHED_COMMIT;
}

static void cmd_sched_read(const uint8_t *arg, uint8_t n)
{
    const sg_schedule_config_t *cfg = (sched != 0) ? sg_schedule_config(sched) : 0;
    const sg_table_t *t;
    uint16_t index, k = 0u, i;
    uint8_t pos;
    if (n != 3u) {
        send_reply(reply_begin(OP_SCHED_READ, R_BAD_LENGTH));
        return;
    }
    if (cfg == 0) {
        send_reply(reply_begin(OP_SCHED_READ, R_NO_SCHEDULE));
        return;
    }
    if (arg[0] > cfg->segments) {
        send_reply(reply_begin(OP_SCHED_READ, R_BAD_ARGUMENT));
        return;
    }
    t = cfg->tables[arg[0]];
    index = get_u16(arg + 1);
    if (index < t->count) {
        k = (uint16_t)(t->count - index);
        k = (k > SCHED_READ_CHUNK) ? (uint16_t)SCHED_READ_CHUNK : k;
    }
    pos = reply_begin(OP_SCHED_READ, (index <= t->count) ? (uint8_t)R_OK : (uint8_t)R_BAD_ARGUMENT);
    pos = put_u8(pos, arg[0]);
    pos = put_u32(pos, sched_lo(cfg, arg[0]));
    pos = put_u32(pos, sched_hi(cfg, arg[0]));
    pos = put_u16(pos, t->count);
    pos = put_u16(pos, t->crc);
    pos = put_u16(pos, sg_table_crc(t->toggle_ticks, t->count));   /* what is in memory now */
    pos = put_u32(pos, t->min_safe_hold_ticks);
    pos = put_u16(pos, index);
    pos = put_u8(pos, (uint8_t)k);
    for (i = 0u; i < k; i++) {
        pos = put_u32(pos, t->toggle_ticks[index + i]);
    }
    send_reply(pos);
}

static void store_schedule(const bench_sched_t *b);

/* sg_schedule_poll() decided on the staged schedule: answer the commit. */
static bool finish_sched_commit(void)
{
    const uint8_t st = sg_schedule_stage_state(sched);
    uint8_t result = R_NOT_IDLE;
    bench_sched_t *b = sched_stage_buf();
    if (st == SG_STAGE_PENDING) {
        return false;
    }
    pending_op = 0u;
    if (st == SG_STAGE_ADOPTED) {
        sched_active = (int8_t)((b == &sched_buf[0]) ? 0 : 1);
        sstage_open = false;
        table_flags = BENCH_FLAG_TABLE_STORED;
        store_schedule(b);
        result = R_OK;
        sched_source = 1u;
        if ((table_flags & BENCH_FLAG_TABLE_STORED) == 0u) {
            result = R_STORE_FAILED;   /* in use from RAM; the stored one is unchanged */
            sched_source = 2u;
        }
    }
    sched_commit_reply(result, SCHED_NO_TABLE, b);
    return true;
}

/* Status: the latched (or next) segment, the tables, the last hoist reading. */
static uint8_t put_sched_status(uint8_t pos, uint32_t now)
{
    const sg_schedule_config_t *cfg = (sched != 0) ? sg_schedule_config(sched) : 0;
    uint8_t f;
    if (cfg == 0) {
        pos = put_u8(pos, 0xFFu);
        pos = put_u8(pos, 0u);
        pos = put_u32(pos, 0u);
        return put_u8(pos, 0u);
    }
    f = (uint8_t)((sg_schedule_hoist_valid(sched) ? 1u : 0u)
                  | (sg_schedule_hoist_fresh(sched, now) ? 2u : 0u));
    pos = put_u8(pos, sg_schedule_selected(sched));
    pos = put_u8(pos, (uint8_t)(cfg->segments + 1u));
    pos = put_u32(pos, sg_schedule_hoist_mm(sched));
    return put_u8(pos, f);
}
#else
static uint8_t put_sched_status(uint8_t pos, uint32_t now)
{
    (void)now;
    pos = put_u8(pos, 0xFFu);      /* no schedule in this firmware */
    pos = put_u8(pos, 0u);
    pos = put_u32(pos, 0u);
    return put_u8(pos, 0u);
}
#endif

static void store_table(const sg_table_t *t);

/* The tick ISR finished the posted request: answer it. */
static void finish_pending(void)
{
    uint8_t op = pending_op;
    uint8_t result = mbox_result;
    uint8_t pos;
    mbox_req = REQ_NONE;
    mbox_done = 0u;
    pending_op = 0u;
    if (op == OP_STATUS) {
        pos = reply_begin(OP_STATUS, R_OK);
        pos = put_u8(pos, snap.state);
        pos = put_u8(pos, snap.outputs);
        pos = put_u8(pos, bench_link_flags());
        pos = put_u32(pos, snap.now);
        pos = put_u32(pos, snap.learned_hold);
        pos = put_u16(pos, snap.maneuvers_learned);
        pos = put_u32(pos, snap.last_hold);
        pos = put_u32(pos, snap.remaining);
        pos = put_u16(pos, frame_errors);
        pos = put_u16(pos, rx_overflows);
        pos = put_sched_status(pos, snap.now);     /* 1.2 */
        rx_overflow_flag = false;
        send_reply(pos);
        return;
    }
    if (op == OP_COMMIT) {
        const sg_table_t *t = mbox_table;
        if (result == R_OK) {
            active_buf = (int8_t)((t == &table_desc[0]) ? 0 : 1);
            stage_open = false;
            table_flags = BENCH_FLAG_TABLE_STORED;
            store_table(t);
            if ((table_flags & BENCH_FLAG_TABLE_STORED) == 0u) {
                result = R_STORE_FAILED;
            }
        }
        pos = reply_begin(OP_COMMIT, result);
        pos = put_u16(pos, t->count);
        pos = put_u16(pos, t->crc);
        pos = put_u32(pos, t->min_safe_hold_ticks);
        send_reply(pos);
        return;
    }
    send_reply(put_u8(reply_begin(op, result), bench_link_flags()));
}

static void execute(sg_core_t *core, uint8_t op, const uint8_t *arg, uint8_t n)
{
    switch (op) {
    case OP_IDENTIFY:
        cmd_identify(core);
        break;
    case OP_STATUS:
        post(OP_STATUS, REQ_SNAPSHOT);
        break;
    case OP_UPLOAD_BEGIN:
        cmd_upload_begin(arg, n);
        break;
    case OP_UPLOAD_CHUNK:
        cmd_upload_chunk(arg, n);
        break;
    case OP_COMMIT:
        cmd_commit(core);
        break;
    case OP_TABLE_CRC:
        cmd_table_crc(core);
        break;
    case OP_TABLE_READ:
        cmd_table_read(core, arg, n);
        break;
    case OP_ARM:
        if ((n != 1u) || (arg[0] > 1u)) {
            send_reply(reply_begin(op, (n != 1u) ? (uint8_t)R_BAD_LENGTH : (uint8_t)R_BAD_ARGUMENT));
        } else {
            post(op, (arg[0] != 0u) ? (uint8_t)REQ_ARM : (uint8_t)REQ_DISARM);
        }
        break;
    case OP_PRESS:
        if ((n != 1u) || (arg[0] > 1u)) {
            send_reply(reply_begin(op, (n != 1u) ? (uint8_t)R_BAD_LENGTH : (uint8_t)R_BAD_ARGUMENT));
        } else {
            post(op, (arg[0] == 0u) ? (uint8_t)REQ_PRESS_FWD : (uint8_t)REQ_PRESS_REV);
        }
        break;
    case OP_RELEASE:
        post(op, REQ_RELEASE);
        break;
    case OP_ABORT:
        post(op, REQ_ABORT);
        break;
    case OP_TRACE_INFO:
        cmd_trace_info();
        break;
    case OP_TRACE_READ:
        cmd_trace_read(arg, n);
        break;
#if defined(BENCH_SCHEDULE)
    case OP_SCHED_INFO:
        cmd_sched_info();
        break;
    case OP_SCHED_BEGIN:
        cmd_sched_begin(arg, n);
        break;
    case OP_SCHED_TABLE:
        cmd_sched_table(arg, n);
        break;
    case OP_SCHED_CHUNK:
        cmd_sched_chunk(arg, n);
        break;
    case OP_SCHED_COMMIT:
        cmd_sched_commit();
        break;
    case OP_SCHED_READ:
        cmd_sched_read(arg, n);
        break;
#else
    case OP_SCHED_INFO:
        /* an unscheduled tree: no tables, no capacity (the host says why it cannot upload) */
        send_reply(put_u32(put_u16(put_u8(put_u16(put_u16(put_u8(put_u16(put_u8(
            reply_begin(op, R_OK), 0u), 0u), 0u), 0u), 0u), 0u), 0u), 0u));
        break;
    case OP_SCHED_BEGIN:
    case OP_SCHED_TABLE:
    case OP_SCHED_CHUNK:
    case OP_SCHED_COMMIT:
    case OP_SCHED_READ:
        send_reply(reply_begin(op, R_NO_SCHEDULE));
        break;
#endif
    default:
        send_reply(reply_begin(op, R_UNKNOWN_OPCODE));
        break;
    }
}

/* ---- receiver ---------------------------------------------------------------------- */

static void frame_error(void)
{
    if (frame_errors < UINT16_MAX) {
        frame_errors++;            /* saturates: a flood never reads as "no errors" */
    }
    if (!nak_sent) {
        send_nak(NAK_FRAME);
    }
}

/* Remembers the block of the command being executed: a retransmission is that block again,
 * byte for byte (docs/protocol.md, "Reliability"). */
static void remember_command(const uint8_t *block, uint8_t len)
{
    uint8_t i;
    for (i = 0u; i < len; i++) {
        last_cmd[i] = block[i];
    }
    last_cmd_len = len;
}

static bool same_as_last_command(const uint8_t *block, uint8_t len)
{
    uint8_t i;
    if (len != last_cmd_len) {
        return false;
    }
    for (i = 0u; i < len; i++) {
        if (block[i] != last_cmd[i]) {
            return false;
        }
    }
    return true;
}

/* A complete, CRC-checked block of len bytes: sequence logic, then the command. */
static void on_frame(sg_core_t *core, const uint8_t *block, uint8_t len)
{
    const uint8_t seq = (uint8_t)(block[1] & 0x0Fu);
    const uint8_t *payload = &block[2];
    const uint8_t n = (uint8_t)(len - BENCH_MIN_BLOCK);
    uint8_t op;
    nak_sent = false;
    if (n == 0u) {
        return;                        /* an empty block (host keep-alive): nothing to do */
    }
    op = payload[0];
    if ((op == OP_IDENTIFY) || (seq == expected_seq)) {
        /* identify opens a session whatever the sequence number: it is idempotent. */
        expected_seq = (uint8_t)((seq + 1u) & 0x0Fu);
        remember_command(block, len);
        execute(core, op, payload + 1, (uint8_t)(n - 1u));
    } else if (seq == ((expected_seq + 15u) & 0x0Fu)) {
        if (reply_cached && same_as_last_command(block, len)) {
            /* The host did not get our reply and sent the command again: answer, don't redo. */
            BENCH_UART(PutArray)(tx_block, tx_len);
        } else {
            /* The last command's number on another command: not executed, NAKed so that
             * the host renumbers it (it must not take this for a lost reply). */
            send_nak(NAK_REUSED);
        }
    } else {
        send_nak(NAK_SEQUENCE);
    }
}

/* One received byte through the framing state machine (docs/protocol.md, "Receiver"). */
static void rx_byte(sg_core_t *core, uint8_t b)
{
    if (rx_hunting) {
        if (b == BENCH_SYNC) {
            rx_hunting = false;
        }
        return;
    }
    if (rx_len == 0u) {
        if (b == BENCH_SYNC) {
            return;                    /* between blocks: SYNC bytes are padding */
        }
        if ((b < BENCH_MIN_BLOCK) || (b > BENCH_MAX_BLOCK)) {
            rx_hunting = true;
            frame_error();
            return;
        }
    }
    rx_block[rx_len] = b;
    rx_len++;
    if (rx_len == rx_block[0]) {
        uint8_t n = rx_len;
        rx_len = 0u;
        if ((b != BENCH_SYNC) || ((rx_block[1] & 0xF0u) != BENCH_SEQ_MARK)
            || (crc16(rx_block, (uint16_t)(n - 3u))
                != (uint16_t)(((uint16_t)rx_block[n - 3u] << 8) | rx_block[n - 2u]))) {
            rx_hunting = (b != BENCH_SYNC);   /* a bad block ending on SYNC is aligned */
            frame_error();
            return;
        }
        on_frame(core, rx_block, n);
    }
}

void bench_link_poll(sg_core_t *core)
{
    uint8_t budget = BENCH_POLL_MAX_BYTES;
    uint8_t status;
#if defined(BENCH_SCHEDULE)
    if ((pending_op == OP_SCHED_COMMIT) && !finish_sched_commit()) {
        return;                        /* sg_schedule_poll() has not decided yet */
    }
#endif
    if (pending_op != 0u) {
        if (mbox_done == 0u) {
            return;                    /* the tick ISR has not taken the request yet */
        }
        finish_pending();
    }
    status = BENCH_UART(ReadRxStatus)();
    if ((status & (BENCH_UART(RX_STS_SOFT_BUFF_OVER) | BENCH_UART(RX_STS_OVERRUN))) != 0u) {
        if (rx_overflows < UINT16_MAX) {
            rx_overflows++;
        }
        rx_overflow_flag = true;
    }
    if ((rx_len != 0u) && ((uint32_t)(core->now - rx_last_tick) > BENCH_RX_TIMEOUT_TICKS)) {
        rx_len = 0u;                   /* the rest of this block never came */
        frame_error();
    }
    while ((budget > 0u) && (pending_op == 0u) && (BENCH_UART(GetRxBufferSize)() > 0u)) {
        /* ReadRxData, not GetChar: 0x00 is a data byte here, not "nothing received". */
        rx_byte(core, BENCH_UART(ReadRxData)());
        rx_last_tick = core->now;
        budget--;
    }
}

/* ---- tick ISR hooks: O(1) ---------------------------------------------------------- */

static uint8_t isr_execute(sg_core_t *core, uint8_t physical, uint8_t req)
{
    const uint8_t joy = (uint8_t)(physical & SG_IN_JOY_MASK);
    bool deflected = (joy == SG_IN_JOY_FWD) || (joy == SG_IN_JOY_REV);
    switch (req) {
    case REQ_SNAPSHOT:
        snap.state = (uint8_t)core->state;
        snap.outputs = sg_core_output_bits(core);
        snap.now = core->now;
        snap.learned_hold = sg_core_learned_hold_ticks(core);
        snap.maneuvers_learned = core->maneuvers_learned;
        snap.last_hold = core->last_hold_ticks;
        snap.remaining = sg_core_remaining_to_release_ticks(core);
        return R_OK;
    case REQ_COMMIT:
        /* O(1): the main loop verified shape and CRC (sg_core_verify_table, cmd_commit);
         * the swap activates only that verified candidate, and only when idle. */
        if (!sg_core_idle(core)) {
            return R_NOT_IDLE;
        }
        return sg_core_set_table(core, mbox_table) ? (uint8_t)R_OK : (uint8_t)R_INVALID_TABLE;
    case REQ_ARM:
        armed = true;
        return R_OK;
    case REQ_DISARM:
        armed = false;
        bench_fwd = false;             /* a bench press ends as a release, not an abort */
        bench_rev = false;
        return R_OK;
    case REQ_PRESS_FWD:
    case REQ_PRESS_REV:
        if (!armed) {
            return R_NOT_ARMED;
        }
        if (deflected) {
            return R_JOYSTICK_ACTIVE;
        }
        if (core->state == SG_LOCKOUT) {
            return R_LOCKED_OUT;
        }
        bench_fwd = (req == REQ_PRESS_FWD);
        bench_rev = (req == REQ_PRESS_REV);
        return R_OK;
    case REQ_RELEASE:
        bench_fwd = false;
        bench_rev = false;
        return R_OK;
    case REQ_ABORT:
        sg_core_abort(core);           /* run off on this tick; locked out until neutral */
        bench_fwd = false;
        bench_rev = false;
        armed = false;
        return R_OK;
    default:
        return R_UNKNOWN_OPCODE;
    }
}

uint8_t bench_link_tick_inputs(sg_core_t *core, uint8_t physical_bits)
{
    uint8_t req = mbox_req;
    uint8_t in = physical_bits;
    if ((req != REQ_NONE) && (mbox_done == 0u)) {
        mbox_result = isr_execute(core, physical_bits, req);
        mbox_done = 1u;
    }
    if (bench_fwd) {
        in = (uint8_t)(in | SG_IN_JOY_FWD);
    }
    if (bench_rev) {
        in = (uint8_t)(in | SG_IN_JOY_REV);
    }
    return in;
}

void bench_link_tick_outputs(const sg_core_t *core, uint8_t out_bits)
{
    uint8_t bits = (uint8_t)(out_bits & (SG_OUT_RUN | SG_OUT_DIR_FWD | SG_OUT_DIR_REV));
    uint8_t state = (uint8_t)core->state;
    bool moving_before = (trace_prev_state == (uint8_t)SG_PRESSED)
                         || (trace_prev_state == (uint8_t)SG_RELEASING);
    if ((state == (uint8_t)SG_PRESSED) && !moving_before) {
        /* A new maneuver: the ring restarts (O(1)); readers see the new generation. */
        trace_gen = (uint16_t)(trace_gen + 1u);
        trace_count = 0u;
        trace_dropped = 0u;
        trace_press_tick = core->press_tick;
        trace_release_tick = 0u;
        trace_mflags = 1u;
    }
    if ((state == (uint8_t)SG_RELEASING) && ((trace_mflags & 2u) == 0u)) {
        trace_release_tick = core->release_tick - trace_press_tick;
        trace_mflags = (uint8_t)(trace_mflags | 2u);
    }
    if (bits != trace_prev_bits) {
        uint16_t i = trace_count;
        if (i < BENCH_TRACE_CAPACITY) {
            trace[i].tick = core->now - trace_press_tick;
            trace[i].bits = bits;
            trace_count = (uint16_t)(i + 1u);   /* after the entry: readers see it whole */
        } else {
            trace_dropped = (uint16_t)(trace_dropped + 1u);
        }
        trace_prev_bits = bits;
    }
    trace_prev_state = state;
}

/* ---- persistence: the committed table (or schedule) in EEPROM, two slots (A/B) -------
 * Table image: "SGT2", seq (u32 LE), count (u16 LE), table crc (u16 LE), the instants (u32 LE
 * each), image crc (CRC-16/CCITT-FALSE over everything before it, u16 LE).
 * Schedule image (scheduled trees): "SGS1", seq u32, tables u8 (fallback included), 0 u8,
 * schedule crc u16, per table (fallback first) lo mm u32, hi mm u32, count u16, table crc u16,
 * then every table's instants (u32 each, table after table), image crc u16.
 *
 * Slot s (0 = A, 1 = B) holds TABLE_SLOT_ROWS rows at row BENCH_EEPROM_ROW0 + s *
 * TABLE_SLOT_ROWS (where a table image always was), and in scheduled trees EXT_ROWS more at
 * EXT_ROW0 + s * EXT_ROWS (a schedule image is longer than a table's), so a table stored by
 * an unscheduled firmware is still found.
 *
 * Power-cut safety ("old or new, never lost"): a commit writes only the slot that does NOT
 * hold the image start-up would load, in three steps - its header row zeroed (the slot now
 * reads as blank), its other rows, then its header row with seq = stored seq + 1 - and reads
 * the slot back. Until the last step lands, start-up still finds the old slot valid and the
 * new one blank or failing its CRC; after it, the new slot is valid and newer. At start-up
 * the valid slot with the newer seq (serial-number order) wins, whatever each holds; a slot
 * is valid only if every table in it passes the same rules as an upload. */

#define IMAGE_HEAD 12u
#define IMAGE_MAX (IMAGE_HEAD + 4u * SG_TABLE_CAPACITY + 2u)
#define TABLE_SLOT_ROWS ((IMAGE_MAX + BENCH_EEPROM_ROW_SIZE - 1u) / BENCH_EEPROM_ROW_SIZE)
#if defined(BENCH_SCHEDULE)
#define SLOT_ROWS BENCH_SCHED_SLOT_ROWS
#define SCHED_RECORD 12u
#else
#define SLOT_ROWS TABLE_SLOT_ROWS
#endif
#define EXT_ROWS (SLOT_ROWS - TABLE_SLOT_ROWS)
#define EXT_ROW0 (BENCH_EEPROM_ROW0 + 2u * TABLE_SLOT_ROWS)

#if defined(CYDEV_EE_SIZE)
typedef char bench_eeprom_slots_fit[((EXT_ROW0 + 2u * EXT_ROWS) * BENCH_EEPROM_ROW_SIZE
                                     <= CYDEV_EE_SIZE) ? 1 : -1];
#endif

static int8_t stored_slot = -1;   /* the slot start-up would load now; -1: none */
static uint32_t stored_seq;

/* What a commit writes: a table, or (scheduled trees) a schedule. */
typedef struct {
    const sg_table_t *table;      /* NULL: the schedule */
#if defined(BENCH_SCHEDULE)
    const bench_sched_t *sched;
#endif
    uint32_t seq;
    uint16_t body;                /* bytes before the image crc */
    uint16_t crc;                 /* the image crc (once computed) */
} bench_image_t;

static uint16_t slot_row(uint8_t slot, uint16_t r)
{
    return (r < TABLE_SLOT_ROWS) ? (uint16_t)(BENCH_EEPROM_ROW0 + (uint16_t)slot * TABLE_SLOT_ROWS + r)
                                 : (uint16_t)(EXT_ROW0 + (uint16_t)slot * EXT_ROWS + (r - TABLE_SLOT_ROWS));
}

static uint8_t slot_byte(uint8_t slot, uint16_t i)
{
    return BENCH_EEPROM(ReadByte)((uint16_t)(slot_row(slot, (uint16_t)(i / BENCH_EEPROM_ROW_SIZE))
                                             * BENCH_EEPROM_ROW_SIZE + i % BENCH_EEPROM_ROW_SIZE));
}

/* a is newer than b: 1 <= a - b < 2^31 (a commit counter never gets near a wrap, but a
 * hostile image may hold any value; the order stays defined). */
static bool seq_newer(uint32_t a, uint32_t b)
{
    return (uint32_t)(a - b - 1u) < 0x7FFFFFFFu;
}

static uint8_t byte_of(uint32_t v, uint16_t k)
{
    return (uint8_t)(v >> (8u * k));
}

#if defined(BENCH_SCHEDULE)
static uint8_t sched_body_byte(const bench_sched_t *b, uint32_t seq, uint16_t i)
{
    static const uint8_t magic[4] = { 'S', 'G', 'S', '1' };
    const uint16_t records = (uint16_t)(IMAGE_HEAD + SCHED_RECORD * b->n_tables);
    if (i < 4u) {
        return magic[i];
    }
    if (i < 8u) {
        return byte_of(seq, (uint16_t)(i - 4u));
    }
    if (i < 10u) {
        return (i == 8u) ? b->n_tables : 0u;
    }
    if (i < IMAGE_HEAD) {
        return byte_of(b->crc, (uint16_t)(i - 10u));
    }
    if (i < records) {
        const uint8_t t = (uint8_t)((i - IMAGE_HEAD) / SCHED_RECORD);
        const uint16_t k = (uint16_t)((i - IMAGE_HEAD) % SCHED_RECORD);
        if (k < 4u) {
            return byte_of(sched_lo(&b->cfg, t), k);
        }
        if (k < 8u) {
            return byte_of(sched_hi(&b->cfg, t), (uint16_t)(k - 4u));
        }
        return byte_of((k < 10u) ? b->tables[t].count : b->tables[t].crc, (uint16_t)(k & 1u));
    }
    {
        const uint16_t k = (uint16_t)(i - records);
        return byte_of(b->ticks[k >> 2], (uint16_t)(k & 3u));
    }
}
#endif

static uint8_t body_byte(const bench_image_t *im, uint16_t i)
{
    static const uint8_t magic[4] = { 'S', 'G', 'T', '2' };
    const sg_table_t *t = im->table;
#if defined(BENCH_SCHEDULE)
    if (t == 0) {
        return sched_body_byte(im->sched, im->seq, i);
    }
#endif
    if (i < 4u) {
        return magic[i];
    }
    if (i < 8u) {
        return byte_of(im->seq, (uint16_t)(i - 4u));
    }
    if (i < 10u) {
        return byte_of(t->count, (uint16_t)(i - 8u));
    }
    if (i < IMAGE_HEAD) {
        return byte_of(t->crc, (uint16_t)(i - 10u));
    }
    {
        const uint16_t k = (uint16_t)(i - IMAGE_HEAD);
        return byte_of(t->toggle_ticks[k >> 2], (uint16_t)(k & 3u));
    }
}

static uint8_t image_byte(const bench_image_t *im, uint16_t i)
{
    if (i < im->body) {
        return body_byte(im, i);
    }
    return byte_of(im->crc, (uint16_t)(i - im->body));
}

/* Row r of the image (zeros past its end, or all zeros: the "erased header"). */
static bool write_row(uint8_t slot, uint16_t r, const bench_image_t *im, bool zeros)
{
    uint8_t row[BENCH_EEPROM_ROW_SIZE];
    const uint16_t total = (uint16_t)(im->body + 2u);
    uint16_t i;
    for (i = 0u; i < BENCH_EEPROM_ROW_SIZE; i++) {
        uint16_t k = (uint16_t)(r * BENCH_EEPROM_ROW_SIZE + i);
        row[i] = (!zeros && (k < total)) ? image_byte(im, k) : 0u;
    }
    return BENCH_EEPROM(Write)(row, (uint8_t)slot_row(slot, r)) == CYRET_SUCCESS;
}

/* Writes the image into the spare slot (see above); clears BENCH_FLAG_TABLE_STORED on failure. */
static void store_image(bench_image_t *im)
{
    const uint8_t slot = (stored_slot == 0) ? 1u : 0u;
    const uint16_t total = (uint16_t)(im->body + 2u);
    const uint16_t rows = (uint16_t)((total + BENCH_EEPROM_ROW_SIZE - 1u) / BENCH_EEPROM_ROW_SIZE);
    uint16_t crc = 0xFFFFu;
    uint16_t i;
    uint16_t r;
    bool ok;
    im->seq = (stored_slot < 0) ? 1u : (uint32_t)(stored_seq + 1u);
    for (i = 0u; i < im->body; i++) {
        crc = sg_crc16_update(crc, body_byte(im, i));
    }
    im->crc = crc;
    (void)BENCH_EEPROM(UpdateTemperature)();
    ok = write_row(slot, 0u, im, true);
    for (r = 1u; ok && (r < rows); r++) {
        ok = write_row(slot, r, im, false);
    }
    ok = ok && write_row(slot, 0u, im, false);
    for (i = 0u; ok && (i < total); i++) {
        ok = (slot_byte(slot, i) == image_byte(im, i));
    }
    if (!ok) {
        table_flags = (uint8_t)(table_flags & (uint8_t)~BENCH_FLAG_TABLE_STORED);
        return;
    }
    stored_slot = (int8_t)slot;
    stored_seq = im->seq;
}

static void store_table(const sg_table_t *t)
{
    bench_image_t im;
    im.table = t;
#if defined(BENCH_SCHEDULE)
    im.sched = 0;
#endif
    im.seq = 0u;
    im.crc = 0u;
    im.body = (uint16_t)(IMAGE_HEAD + 4u * t->count);
    store_image(&im);
}

#if defined(BENCH_SCHEDULE)
static void store_schedule(const bench_sched_t *b)
{
    bench_image_t im;
    im.table = 0;
    im.sched = b;
    im.seq = 0u;
    im.crc = 0u;
    im.body = (uint16_t)(IMAGE_HEAD + SCHED_RECORD * b->n_tables + 4u * b->used);
    store_image(&im);
}
#endif

/* What one slot holds, judged at start-up. */
enum { SLOT_INVALID = 0, SLOT_TABLE, SLOT_SCHEDULE };

/* Reads a table image of slot `slot` (header `head`) into RAM buffer `slot`. */
static bool read_table_slot(uint8_t slot, const uint8_t *head, uint16_t image_crc)
{
    const uint16_t count = get_u16(&head[8]);
    uint16_t i, body;
    uint32_t hold = 0u;
    uint32_t *ticks = table_ticks[slot];
    if ((count == 0u) || (count > SG_TABLE_CAPACITY)) {
        return false;
    }
    body = (uint16_t)(IMAGE_HEAD + 4u * count);
    for (i = IMAGE_HEAD; i < body; i++) {
        uint8_t b = slot_byte(slot, i);
        uint16_t k = (uint16_t)(i - IMAGE_HEAD);
        image_crc = sg_crc16_update(image_crc, b);
        if ((k & 3u) == 0u) {
            ticks[k >> 2] = 0u;
        }
        ticks[k >> 2] |= (uint32_t)b << (8u * (k & 3u));
    }
    if (image_crc != (uint16_t)((uint16_t)slot_byte(slot, body)
                                | (uint16_t)((uint16_t)slot_byte(slot, (uint16_t)(body + 1u)) << 8))) {
        return false;
    }
    /* Checked before anything is computed from the instants: the image is data from
     * outside, held to the rule an upload is held to. */
    if ((sg_table_crc(ticks, count) != get_u16(&head[10])) || !table_accepted(ticks, count, &hold)) {
        return false;
    }
    table_desc[slot].toggle_ticks = ticks;
    table_desc[slot].count = count;
    table_desc[slot].crc = get_u16(&head[10]);
    table_desc[slot].min_safe_hold_ticks = hold;
    return true;
}

#if defined(BENCH_SCHEDULE)
/* Reads a schedule image of slot `slot` into schedule buffer `slot`, held to every rule of
 * an upload (sched_check) and to its schedule CRC. */
static bool read_sched_slot(uint8_t slot, const uint8_t *head, uint16_t image_crc)
{
    bench_sched_t *b = &sched_buf[slot];
    uint32_t lo[SG_SCHEDULE_MAX_TABLES];
    uint32_t hi[SG_SCHEDULE_MAX_TABLES];
    uint16_t i, records, body, used = 0u;
    uint8_t t, bad;
    b->n_tables = head[8];
    if ((sched == 0) || (b->n_tables < 2u) || (b->n_tables > SG_SCHEDULE_MAX_TABLES)) {
        return false;
    }
    records = (uint16_t)(IMAGE_HEAD + SCHED_RECORD * b->n_tables);
    for (i = IMAGE_HEAD; i < records; i++) {
        image_crc = sg_crc16_update(image_crc, slot_byte(slot, i));
    }
    for (t = 0u; t < b->n_tables; t++) {
        uint8_t rec[SCHED_RECORD];
        uint16_t k;
        for (k = 0u; k < SCHED_RECORD; k++) {
            rec[k] = slot_byte(slot, (uint16_t)(IMAGE_HEAD + SCHED_RECORD * t + k));
        }
        lo[t] = get_u32(&rec[0]);
        hi[t] = get_u32(&rec[4]);
        b->tables[t].count = get_u16(&rec[8]);
        b->tables[t].crc = get_u16(&rec[10]);
        if ((b->tables[t].count == 0u) || (b->tables[t].count > (uint16_t)(BENCH_SCHED_POOL - used))) {
            return false;
        }
        used = (uint16_t)(used + b->tables[t].count);
    }
    body = (uint16_t)(records + 4u * used);
    for (i = records; i < body; i++) {
        uint8_t v = slot_byte(slot, i);
        uint16_t k = (uint16_t)(i - records);
        image_crc = sg_crc16_update(image_crc, v);
        if ((k & 3u) == 0u) {
            b->ticks[k >> 2] = 0u;
        }
        b->ticks[k >> 2] |= (uint32_t)v << (8u * (k & 3u));
    }
    if (image_crc != (uint16_t)((uint16_t)slot_byte(slot, body)
                                | (uint16_t)((uint16_t)slot_byte(slot, (uint16_t)(body + 1u)) << 8))) {
        return false;
    }
    if (sched_check(b, lo, hi, &bad) != R_OK) {
        return false;
    }
    sched_link(b, sg_schedule_config(sched)->max_age_ticks);
    b->crc = sched_crc_of(&b->cfg);
    return b->crc == get_u16(&head[10]);
}
#endif

/* Judges slot `slot`: SLOT_TABLE / SLOT_SCHEDULE (read into RAM buffer `slot`, *seq set) or
 * SLOT_INVALID. *blank: the header is erased (all 0x00 or all 0xFF). */
static uint8_t read_slot(uint8_t slot, uint32_t *seq, bool *blank)
{
    uint8_t head[IMAGE_HEAD];
    uint16_t i;
    uint16_t image_crc = 0xFFFFu;
    bool blank0 = true, blank1 = true;
    uint8_t kind = SLOT_INVALID;
    for (i = 0u; i < IMAGE_HEAD; i++) {
        head[i] = slot_byte(slot, i);
        image_crc = sg_crc16_update(image_crc, head[i]);
        blank0 = blank0 && (head[i] == 0x00u);
        blank1 = blank1 && (head[i] == 0xFFu);
    }
    *blank = blank0 || blank1;
    if (*blank || (head[0] != 'S') || (head[1] != 'G')) {
        return SLOT_INVALID;
    }
    if ((head[2] == 'T') && (head[3] == '2')) {
        kind = read_table_slot(slot, head, image_crc) ? (uint8_t)SLOT_TABLE : (uint8_t)SLOT_INVALID;
    }
#if defined(BENCH_SCHEDULE)
    if ((head[2] == 'S') && (head[3] == '1')) {
        kind = read_sched_slot(slot, head, image_crc) ? (uint8_t)SLOT_SCHEDULE : (uint8_t)SLOT_INVALID;
    }
#endif
    *seq = get_u32(&head[4]);
    return kind;
}

/* Activates the newest valid slot; returns false (and says why in table_flags) if none. */
static bool load_table(sg_core_t *core)
{
    uint32_t seq[2] = { 0u, 0u };
    bool blank[2];
    uint8_t kind[2];
    uint8_t pick;
    kind[0] = read_slot(0u, &seq[0], &blank[0]);
    kind[1] = read_slot(1u, &seq[1], &blank[1]);
    if ((kind[0] == SLOT_INVALID) && (kind[1] == SLOT_INVALID)) {
        if (!blank[0] || !blank[1]) {
            table_flags = (uint8_t)(table_flags | BENCH_FLAG_STORE_CORRUPT);
        }
        return false;                  /* nothing (usable) stored: the compiled-in table */
    }
    pick = ((kind[1] != SLOT_INVALID) && ((kind[0] == SLOT_INVALID) || seq_newer(seq[1], seq[0])))
           ? 1u : 0u;
    /* The tick ISR does not run yet: the core (and the schedule) may be called directly. */
#if defined(BENCH_SCHEDULE)
    if (kind[pick] == SLOT_SCHEDULE) {
        bool adopted = sg_schedule_stage(sched, &sched_buf[pick].cfg);
        if (adopted) {
            (void)sg_schedule_poll(sched, core);   /* the core is idle: adopts it now */
            adopted = (sg_schedule_stage_state(sched) == SG_STAGE_ADOPTED);
        }
        if (!adopted) {
            table_flags = (uint8_t)(table_flags | BENCH_FLAG_STORE_CORRUPT);
            return false;
        }
        sched_active = (int8_t)pick;
        sched_source = 1u;
        stored_slot = (int8_t)pick;
        stored_seq = seq[pick];
        return true;
    }
#endif
    if (!sg_core_verify_table(core, &table_desc[pick]) || !sg_core_set_table(core, &table_desc[pick])) {
        table_flags = (uint8_t)(table_flags | BENCH_FLAG_STORE_CORRUPT);
        return false;
    }
    active_buf = (int8_t)pick;
    stored_slot = (int8_t)pick;
    stored_seq = seq[pick];
    return true;
}

void bench_link_init(sg_core_t *core)
{
    rx_len = 0u;
    rx_hunting = false;
    expected_seq = 0u;
    nak_sent = false;
    frame_errors = 0u;
    rx_overflows = 0u;
    rx_overflow_flag = false;
    reply_cached = false;
    last_cmd_len = 0u;
    tx_len = 0u;
    pending_op = 0u;
    active_buf = -1;
    stage_open = false;
    mbox_req = REQ_NONE;
    mbox_done = 0u;
    bench_fwd = false;
    bench_rev = false;
    armed = false;
    trace_count = 0u;
    trace_dropped = 0u;
    trace_gen = 0u;
    trace_mflags = 0u;
    trace_prev_bits = 0u;
    trace_prev_state = (uint8_t)core->state;
    table_flags = 0u;
    stored_slot = -1;
    stored_seq = 0u;
    BENCH_UART(Start)();
    BENCH_EEPROM(Start)();
    if (load_table(core)) {
        table_flags = (uint8_t)(table_flags | BENCH_FLAG_TABLE_STORED);
    } else {
        table_flags = (uint8_t)(table_flags | BENCH_FLAG_TABLE_DEFAULT);
    }
}

uint16_t bench_link_frame_errors(void)
{
    return frame_errors;
}

uint8_t bench_link_flags(void)
{
    uint8_t f = table_flags;
    f = (uint8_t)(f | (armed ? BENCH_FLAG_ARMED : 0u));
    f = (uint8_t)(f | (bench_fwd ? BENCH_FLAG_BENCH_FWD : 0u));
    f = (uint8_t)(f | (bench_rev ? BENCH_FLAG_BENCH_REV : 0u));
    f = (uint8_t)(f | (rx_overflow_flag ? BENCH_FLAG_RX_OVERFLOW : 0u));
    return f;
}
