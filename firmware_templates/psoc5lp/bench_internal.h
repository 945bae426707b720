/*
 * bench_internal.h - what the bench link's C files share, and nothing a caller needs
 * (that is bench_link.h). The link is one protocol (docs/protocol.md) implemented in five
 * files of one idea each:
 *   bench_link.c      framing, sequence numbers, replies, command dispatch, start-up
 *   bench_tick.c      the tick-ISR side: mailbox, bench joystick/arm, status snapshot, trace ring
 *   bench_table.c     single-table upload, verify, commit, read-back
 *   bench_schedule.c  hoist-length schedule staging, commit, read-back (scheduled trees only)
 *   bench_store.c     the committed table or schedule in EEPROM, two slots (A/B)
 * The numbers below are the protocol's; shapegen.bench.protocol uses the same ones (a test
 * compares them).
 */
#ifndef BENCH_INTERNAL_H
#define BENCH_INTERNAL_H

#include "bench_link.h"

#include "project.h"       /* PSoC component APIs: UART, EEPROM (host: the host stubs) */
#include "shaper_tick.h"   /* SG_TICK_US (not shaper_table.h: a new table recompiles no bench file) */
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
#error "bench link: the tick period (SG_TICK_US in shaper_tick.h) is not defined"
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
    uint16_t crc;                 /* of the whole schedule (bench_sched_crc_of) */
    uint16_t used;                /* instants in ticks[] */
    uint8_t n_tables;             /* the fallback included */
} bench_sched_t;
#endif

/* Status snapshot, taken by the tick ISR on REQ_SNAPSHOT. */
typedef struct {
    uint8_t state;
    uint8_t outputs;
    uint32_t now;
    uint32_t learned_hold;
    uint16_t maneuvers_learned;
    uint32_t last_hold;
    uint32_t remaining;
} bench_snapshot_t;

/* Little-endian fields of a command (inline: every command file reads them). */
static inline uint16_t bench_get_u16(const uint8_t *p)
{
    return (uint16_t)((uint16_t)p[0] | (uint16_t)((uint16_t)p[1] << 8));
}

static inline uint32_t bench_get_u32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

/* ---- bench_link.c: framing and replies (main loop only) ---------------------------- */
extern uint8_t bench_pending_op;                 /* a command waiting to be answered; 0 = none */
uint8_t bench_reply_begin(uint8_t op, uint8_t result);
uint8_t bench_put_u8(uint8_t pos, uint8_t v);
uint8_t bench_put_u16(uint8_t pos, uint16_t v);
uint8_t bench_put_u32(uint8_t pos, uint32_t v);
void bench_send_reply(uint8_t end);
void bench_post(uint8_t op, uint8_t req);       /* hands request req to the tick ISR */

/* ---- bench_tick.c: shared with the tick ISR ---------------------------------------- */
/* Mailbox main loop -> tick ISR. The main loop writes the arguments, then req; the ISR
 * executes and sets done; the main loop reads the result and clears req, then done. */
extern volatile uint8_t bench_mbox_req;
extern volatile uint8_t bench_mbox_done;
extern volatile uint8_t bench_mbox_result;
extern const sg_table_t *volatile bench_mbox_table;
/* Bench stand-ins for the joystick and the arm switch: written by the tick ISR only. */
extern volatile bool bench_fwd;
extern volatile bool bench_rev;
extern volatile bool bench_armed;
extern volatile bench_snapshot_t bench_snap;
void bench_tick_init(const sg_core_t *core);
void bench_cmd_trace_info(void);
void bench_cmd_trace_read(const uint8_t *arg, uint8_t n);

/* ---- bench_table.c: the single table ------------------------------------------------ */
/* The compiled-in table (const, in flash) plus two RAM buffers; the one that is not active
 * receives uploads. */
extern uint32_t bench_table_ticks[2][SG_TABLE_CAPACITY];
extern sg_table_t bench_table_desc[2];
extern int8_t bench_active_buf;                  /* -1: the compiled-in table is active */
extern uint8_t bench_table_flags;                /* BENCH_FLAG_TABLE_* and STORE_CORRUPT */
void bench_table_init(void);
bool bench_table_accepted(const uint32_t *t, uint16_t n, uint32_t *hold);
void bench_cmd_upload_begin(const uint8_t *arg, uint8_t n);
void bench_cmd_upload_chunk(const uint8_t *arg, uint8_t n);
void bench_cmd_commit(sg_core_t *core);
void bench_cmd_table_crc(const sg_core_t *core);
void bench_cmd_table_read(const sg_core_t *core, const uint8_t *arg, uint8_t n);
void bench_finish_commit(uint8_t result);       /* the tick ISR swapped (or refused) the table */

/* ---- bench_schedule.c: hoist-length schedules ---------------------------------------- */
uint8_t bench_put_sched_status(uint8_t pos, uint32_t now);
#if defined(BENCH_SCHEDULE)
extern sg_schedule_t *bench_schedule;               /* main.c's (main loop only); NULL: none */
extern bench_sched_t bench_sched_buf[2];
extern int8_t bench_sched_active;                /* -1: the compiled-in schedule's tables are in use */
extern uint8_t bench_sched_source;               /* 0 compiled-in, 1 stored (EEPROM), 2 RAM (store failed) */
uint32_t bench_sched_lo(const sg_schedule_config_t *cfg, uint8_t i);
uint32_t bench_sched_hi(const sg_schedule_config_t *cfg, uint8_t i);
uint16_t bench_sched_crc_of(const sg_schedule_config_t *cfg);
void bench_sched_link(bench_sched_t *b, uint32_t max_age_ticks);
uint8_t bench_sched_check(bench_sched_t *b, const uint32_t *lo, const uint32_t *hi, uint8_t *bad);
bool bench_finish_sched_commit(void);
void bench_cmd_sched_info(void);
void bench_cmd_sched_begin(const uint8_t *arg, uint8_t n);
void bench_cmd_sched_table(const uint8_t *arg, uint8_t n);
void bench_cmd_sched_chunk(const uint8_t *arg, uint8_t n);
void bench_cmd_sched_commit(void);
void bench_cmd_sched_read(const uint8_t *arg, uint8_t n);
#endif

/* ---- bench_store.c: EEPROM persistence ------------------------------------------------ */
/* Starts the EEPROM and activates the newest valid stored slot; false (and bench_table_flags says
 * why) if none. Before the tick interrupt runs. */
bool bench_load_stored(sg_core_t *core);
void bench_store_table(const sg_table_t *t);
#if defined(BENCH_SCHEDULE)
void bench_store_schedule(const bench_sched_t *b);
#endif

#endif /* BENCH_INTERNAL_H */
