/*
 * bench_link.c - the bench serial link, controller side (protocol v1, docs/protocol.md):
 * framing, sequence numbers and retransmissions, replies, the command dispatch and start-up.
 * It is the one file that knows the wire; the commands' work lives in the files listed in
 * bench_internal.h, so that the receiver can be read (and fuzzed) apart from what it drives.
 *
 * Block: LEN SEQ PAYLOAD CRC16(hi,lo) SYNC, LEN = whole block (5..64), SEQ = 0x10 | seq,
 * CRC-16/CCITT-FALSE over LEN SEQ PAYLOAD, SYNC = 0x7E (Klipper's MCU framing).
 * See bench_link.h for the split between the UART ISR, the main loop and the tick ISR.
 */
#include "bench_internal.h"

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

/* A command waiting for the tick ISR (or, for a schedule, for sg_schedule_poll()). */
uint8_t bench_pending_op;        /* 0 = none */

/* ---- little helpers ---------------------------------------------------------------- */

static uint16_t bench_crc16(const uint8_t *p, uint16_t n)
{
    uint16_t crc = 0xFFFFu;
    uint16_t i;
    for (i = 0u; i < n; i++) {
        crc = sg_crc16_update(crc, p[i]);
    }
    return crc;
}

/* ---- replies ----------------------------------------------------------------------- */

uint8_t bench_reply_begin(uint8_t op, uint8_t result)
{
    tx_block[2] = (uint8_t)(op | BENCH_RESPONSE);
    tx_block[3] = result;
    return 4u;
}

uint8_t bench_put_u8(uint8_t pos, uint8_t v)
{
    tx_block[pos] = v;
    return (uint8_t)(pos + 1u);
}

uint8_t bench_put_u16(uint8_t pos, uint16_t v)
{
    tx_block[pos] = (uint8_t)(v & 0xFFu);
    tx_block[pos + 1u] = (uint8_t)(v >> 8);
    return (uint8_t)(pos + 2u);
}

uint8_t bench_put_u32(uint8_t pos, uint32_t v)
{
    pos = bench_put_u16(pos, (uint16_t)(v & 0xFFFFu));
    return bench_put_u16(pos, (uint16_t)(v >> 16));
}

/* Frames tx_block[2 .. end) with the current expected sequence number and sends it. */
static void send_block(uint8_t end)
{
    uint16_t crc;
    tx_len = (uint8_t)(end + 3u);
    tx_block[0] = tx_len;
    tx_block[1] = (uint8_t)(BENCH_SEQ_MARK | expected_seq);
    crc = bench_crc16(tx_block, end);
    tx_block[end] = (uint8_t)(crc >> 8);
    tx_block[end + 1u] = (uint8_t)(crc & 0xFFu);
    tx_block[end + 2u] = BENCH_SYNC;
    BENCH_UART(PutArray)(tx_block, tx_len);
}

void bench_send_reply(uint8_t end)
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

void bench_post(uint8_t op, uint8_t req)
{
    bench_pending_op = op;
    bench_mbox_req = req;
}

static void cmd_identify(const sg_core_t *core)
{
    const char *name = BENCH_FW_NAME;
    uint8_t pos = bench_reply_begin(OP_IDENTIFY, R_OK);
    pos = bench_put_u8(pos, BENCH_PROTOCOL_MAJOR);
    pos = bench_put_u8(pos, BENCH_PROTOCOL_MINOR);
    pos = bench_put_u8(pos, BENCH_FW_MAJOR);
    pos = bench_put_u8(pos, BENCH_FW_MINOR);
    pos = bench_put_u8(pos, BENCH_FW_PATCH);
    pos = bench_put_u32(pos, (uint32_t)BENCH_TICK_US);
    pos = bench_put_u16(pos, SG_TABLE_CAPACITY);
    pos = bench_put_u16(pos, BENCH_TRACE_CAPACITY);
    pos = bench_put_u8(pos, BENCH_MAX_BLOCK);
    pos = bench_put_u8(pos, bench_link_flags());
    /* core->table changes only by a REQ_COMMIT this loop posted: stable here. */
    pos = bench_put_u16(pos, core->table->count);
    pos = bench_put_u16(pos, core->table->crc);
    while ((*name != '\0') && (pos < (uint8_t)(BENCH_MAX_BLOCK - 3u))) {
        pos = bench_put_u8(pos, (uint8_t)*name);
        name++;
    }
    bench_send_reply(pos);
}

#if !defined(BENCH_SCHEDULE)
uint8_t bench_put_sched_status(uint8_t pos, uint32_t now)
{
    (void)now;
    pos = bench_put_u8(pos, 0xFFu);      /* no schedule in this firmware */
    pos = bench_put_u8(pos, 0u);
    pos = bench_put_u32(pos, 0u);
    return bench_put_u8(pos, 0u);
}
#endif

/* The tick ISR finished the posted request: answer it. */
static void finish_pending(void)
{
    uint8_t op = bench_pending_op;
    uint8_t result = bench_mbox_result;
    bench_mbox_req = REQ_NONE;
    bench_mbox_done = 0u;
    bench_pending_op = 0u;
    if (op == OP_STATUS) {
        uint8_t pos = bench_reply_begin(OP_STATUS, R_OK);
        pos = bench_put_u8(pos, bench_snap.state);
        pos = bench_put_u8(pos, bench_snap.outputs);
        pos = bench_put_u8(pos, bench_link_flags());
        pos = bench_put_u32(pos, bench_snap.now);
        pos = bench_put_u32(pos, bench_snap.learned_hold);
        pos = bench_put_u16(pos, bench_snap.maneuvers_learned);
        pos = bench_put_u32(pos, bench_snap.last_hold);
        pos = bench_put_u32(pos, bench_snap.remaining);
        pos = bench_put_u16(pos, frame_errors);
        pos = bench_put_u16(pos, rx_overflows);
        pos = bench_put_sched_status(pos, bench_snap.now);     /* 1.2 */
        rx_overflow_flag = false;
        bench_send_reply(pos);
        return;
    }
    if (op == OP_COMMIT) {
        bench_finish_commit(result);
        return;
    }
    bench_send_reply(bench_put_u8(bench_reply_begin(op, result), bench_link_flags()));
}

static void execute(sg_core_t *core, uint8_t op, const uint8_t *arg, uint8_t n)
{
    switch (op) {
    case OP_IDENTIFY:
        cmd_identify(core);
        break;
    case OP_STATUS:
        bench_post(OP_STATUS, REQ_SNAPSHOT);
        break;
    case OP_UPLOAD_BEGIN:
        bench_cmd_upload_begin(arg, n);
        break;
    case OP_UPLOAD_CHUNK:
        bench_cmd_upload_chunk(arg, n);
        break;
    case OP_COMMIT:
        bench_cmd_commit(core);
        break;
    case OP_TABLE_CRC:
        bench_cmd_table_crc(core);
        break;
    case OP_TABLE_READ:
        bench_cmd_table_read(core, arg, n);
        break;
    case OP_ARM:
        if ((n != 1u) || (arg[0] > 1u)) {
            bench_send_reply(bench_reply_begin(op, (n != 1u) ? (uint8_t)R_BAD_LENGTH : (uint8_t)R_BAD_ARGUMENT));
        } else {
            bench_post(op, (arg[0] != 0u) ? (uint8_t)REQ_ARM : (uint8_t)REQ_DISARM);
        }
        break;
    case OP_PRESS:
        if ((n != 1u) || (arg[0] > 1u)) {
            bench_send_reply(bench_reply_begin(op, (n != 1u) ? (uint8_t)R_BAD_LENGTH : (uint8_t)R_BAD_ARGUMENT));
        } else {
            bench_post(op, (arg[0] == 0u) ? (uint8_t)REQ_PRESS_FWD : (uint8_t)REQ_PRESS_REV);
        }
        break;
    case OP_RELEASE:
        bench_post(op, REQ_RELEASE);
        break;
    case OP_ABORT:
        bench_post(op, REQ_ABORT);
        break;
    case OP_TRACE_INFO:
        bench_cmd_trace_info();
        break;
    case OP_TRACE_READ:
        bench_cmd_trace_read(arg, n);
        break;
#if defined(BENCH_SCHEDULE)
    case OP_SCHED_INFO:
        bench_cmd_sched_info();
        break;
    case OP_SCHED_BEGIN:
        bench_cmd_sched_begin(arg, n);
        break;
    case OP_SCHED_TABLE:
        bench_cmd_sched_table(arg, n);
        break;
    case OP_SCHED_CHUNK:
        bench_cmd_sched_chunk(arg, n);
        break;
    case OP_SCHED_COMMIT:
        bench_cmd_sched_commit();
        break;
    case OP_SCHED_READ:
        bench_cmd_sched_read(arg, n);
        break;
#else
    case OP_SCHED_INFO:
        /* an unscheduled tree: no tables, no capacity (the host says why it cannot upload) */
        bench_send_reply(bench_put_u32(bench_put_u16(bench_put_u8(bench_put_u16(bench_put_u16(bench_put_u8(bench_put_u16(bench_put_u8(
            bench_reply_begin(op, R_OK), 0u), 0u), 0u), 0u), 0u), 0u), 0u), 0u));
        break;
    case OP_SCHED_BEGIN:
    case OP_SCHED_TABLE:
    case OP_SCHED_CHUNK:
    case OP_SCHED_COMMIT:
    case OP_SCHED_READ:
        bench_send_reply(bench_reply_begin(op, R_NO_SCHEDULE));
        break;
#endif
    default:
        bench_send_reply(bench_reply_begin(op, R_UNKNOWN_OPCODE));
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
            || (bench_crc16(rx_block, (uint16_t)(n - 3u))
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
    if ((bench_pending_op == OP_SCHED_COMMIT) && !bench_finish_sched_commit()) {
        return;                        /* sg_schedule_poll() has not decided yet */
    }
#endif
    if (bench_pending_op != 0u) {
        if (bench_mbox_done == 0u) {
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
    while ((budget > 0u) && (bench_pending_op == 0u) && (BENCH_UART(GetRxBufferSize)() > 0u)) {
        /* ReadRxData, not GetChar: 0x00 is a data byte here, not "nothing received". */
        rx_byte(core, BENCH_UART(ReadRxData)());
        rx_last_tick = core->now;
        budget--;
    }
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
    bench_pending_op = 0u;
    bench_table_init();
    bench_tick_init(core);
    BENCH_UART(Start)();
    if (bench_load_stored(core)) {
        bench_table_flags = (uint8_t)(bench_table_flags | BENCH_FLAG_TABLE_STORED);
    } else {
        bench_table_flags = (uint8_t)(bench_table_flags | BENCH_FLAG_TABLE_DEFAULT);
    }
}

uint16_t bench_link_frame_errors(void)
{
    return frame_errors;
}

uint8_t bench_link_flags(void)
{
    uint8_t f = bench_table_flags;
    f = (uint8_t)(f | (bench_armed ? BENCH_FLAG_ARMED : 0u));
    f = (uint8_t)(f | (bench_fwd ? BENCH_FLAG_BENCH_FWD : 0u));
    f = (uint8_t)(f | (bench_rev ? BENCH_FLAG_BENCH_REV : 0u));
    f = (uint8_t)(f | (rx_overflow_flag ? BENCH_FLAG_RX_OVERFLOW : 0u));
    return f;
}
