/*
 * bench_store.c - the committed table (or schedule) in the EEPROM, two slots (A/B), so that
 * a power cut during a commit leaves the old image or the new one, never neither; and the
 * start-up read that holds a stored image to every rule of an upload. Its own file because
 * it is the only code that writes the EEPROM, and its layout is a format of its own
 * (tests/eeprom_support.py writes and judges the same images in Python).
 *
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
#include "bench_internal.h"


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
    const bench_sched_t *schedule;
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
            return byte_of(bench_sched_lo(&b->cfg, t), k);
        }
        if (k < 8u) {
            return byte_of(bench_sched_hi(&b->cfg, t), (uint16_t)(k - 4u));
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
        return sched_body_byte(im->schedule, im->seq, i);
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
        bench_table_flags = (uint8_t)(bench_table_flags & (uint8_t)~BENCH_FLAG_TABLE_STORED);
        return;
    }
    stored_slot = (int8_t)slot;
    stored_seq = im->seq;
}

void bench_store_table(const sg_table_t *t)
{
    bench_image_t im;
    im.table = t;
#if defined(BENCH_SCHEDULE)
    im.schedule = 0;
#endif
    im.seq = 0u;
    im.crc = 0u;
    im.body = (uint16_t)(IMAGE_HEAD + 4u * t->count);
    store_image(&im);
}

#if defined(BENCH_SCHEDULE)
void bench_store_schedule(const bench_sched_t *b)
{
    bench_image_t im;
    im.table = 0;
    im.schedule = b;
    im.seq = 0u;
    im.crc = 0u;
    im.body = (uint16_t)(IMAGE_HEAD + SCHED_RECORD * b->n_tables + 4u * b->used);
    store_image(&im);
}
#endif

/* Reads `words` little-endian tick words of slot `slot` from byte `from` into `ticks`, carrying
 * the image CRC `image_crc` over them; true when it then equals the CRC stored right after
 * them. One reader for table and schedule images, so both are held to the same rule. */
static bool read_slot_ticks(uint8_t slot, uint16_t from, uint16_t words, uint32_t *ticks,
                            uint16_t image_crc)
{
    const uint16_t body = (uint16_t)(from + 4u * words);
    uint16_t i;
    for (i = from; i < body; i++) {
        uint8_t v = slot_byte(slot, i);
        uint16_t k = (uint16_t)(i - from);
        image_crc = sg_crc16_update(image_crc, v);
        if ((k & 3u) == 0u) {
            ticks[k >> 2] = 0u;
        }
        ticks[k >> 2] |= (uint32_t)v << (8u * (k & 3u));
    }
    return image_crc == (uint16_t)((uint16_t)slot_byte(slot, body)
                                   | (uint16_t)((uint16_t)slot_byte(slot, (uint16_t)(body + 1u)) << 8));
}

/* What one slot holds, judged at start-up. */
enum { SLOT_INVALID = 0, SLOT_TABLE, SLOT_SCHEDULE };

/* Reads a table image of slot `slot` (header `head`) into RAM buffer `slot`. */
static bool read_table_slot(uint8_t slot, const uint8_t *head, uint16_t image_crc)
{
    const uint16_t count = bench_get_u16(&head[8]);
    uint32_t hold = 0u;
    uint32_t *ticks = bench_table_ticks[slot];
    if ((count == 0u) || (count > SG_TABLE_CAPACITY)) {
        return false;
    }
    if (!read_slot_ticks(slot, IMAGE_HEAD, count, ticks, image_crc)) {
        return false;
    }
    /* Checked before anything is computed from the instants: the image is data from
     * outside, held to the rule an upload is held to. */
    if ((sg_table_crc(ticks, count) != bench_get_u16(&head[10])) || !bench_table_accepted(ticks, count, &hold)) {
        return false;
    }
    bench_table_desc[slot].toggle_ticks = ticks;
    bench_table_desc[slot].count = count;
    bench_table_desc[slot].crc = bench_get_u16(&head[10]);
    bench_table_desc[slot].min_safe_hold_ticks = hold;
    return true;
}

#if defined(BENCH_SCHEDULE)
/* Reads a schedule image of slot `slot` into schedule buffer `slot`, held to every rule of
 * an upload (bench_sched_check) and to its schedule CRC. */
static bool read_sched_slot(uint8_t slot, const uint8_t *head, uint16_t image_crc)
{
    bench_sched_t *b = &bench_sched_buf[slot];
    uint32_t lo[SG_SCHEDULE_MAX_TABLES];
    uint32_t hi[SG_SCHEDULE_MAX_TABLES];
    uint16_t i, records, used = 0u;
    uint8_t t, bad;
    b->n_tables = head[8];
    if ((bench_schedule == 0) || (b->n_tables < 2u) || (b->n_tables > SG_SCHEDULE_MAX_TABLES)) {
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
        lo[t] = bench_get_u32(&rec[0]);
        hi[t] = bench_get_u32(&rec[4]);
        b->tables[t].count = bench_get_u16(&rec[8]);
        b->tables[t].crc = bench_get_u16(&rec[10]);
        if ((b->tables[t].count == 0u) || (b->tables[t].count > (uint16_t)(BENCH_SCHED_POOL - used))) {
            return false;
        }
        used = (uint16_t)(used + b->tables[t].count);
    }
    if (!read_slot_ticks(slot, records, used, b->ticks, image_crc)) {
        return false;
    }
    if (bench_sched_check(b, lo, hi, &bad) != R_OK) {
        return false;
    }
    bench_sched_link(b, sg_schedule_config(bench_schedule)->max_age_ticks);
    b->crc = bench_sched_crc_of(&b->cfg);
    return b->crc == bench_get_u16(&head[10]);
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
    *seq = bench_get_u32(&head[4]);
    return kind;
}

/* Activates the newest valid slot; returns false (and says why in bench_table_flags) if none. */
static bool load_newest(sg_core_t *core)
{
    uint32_t seq[2] = { 0u, 0u };
    bool blank[2];
    uint8_t kind[2];
    uint8_t pick;
    kind[0] = read_slot(0u, &seq[0], &blank[0]);
    kind[1] = read_slot(1u, &seq[1], &blank[1]);
    if ((kind[0] == SLOT_INVALID) && (kind[1] == SLOT_INVALID)) {
        if (!blank[0] || !blank[1]) {
            bench_table_flags = (uint8_t)(bench_table_flags | BENCH_FLAG_STORE_CORRUPT);
        }
        return false;                  /* nothing (usable) stored: the compiled-in table */
    }
    pick = ((kind[1] != SLOT_INVALID) && ((kind[0] == SLOT_INVALID) || seq_newer(seq[1], seq[0])))
           ? 1u : 0u;
    /* The tick ISR does not run yet: the core (and the schedule) may be called directly. */
#if defined(BENCH_SCHEDULE)
    if (kind[pick] == SLOT_SCHEDULE) {
        bool adopted = sg_schedule_stage(bench_schedule, &bench_sched_buf[pick].cfg);
        if (adopted) {
            (void)sg_schedule_poll(bench_schedule, core);   /* the core is idle: adopts it now */
            adopted = (sg_schedule_stage_state(bench_schedule) == SG_STAGE_ADOPTED);
        }
        if (!adopted) {
            bench_table_flags = (uint8_t)(bench_table_flags | BENCH_FLAG_STORE_CORRUPT);
            return false;
        }
        bench_sched_active = (int8_t)pick;
        bench_sched_source = 1u;
        stored_slot = (int8_t)pick;
        stored_seq = seq[pick];
        return true;
    }
#endif
    if (!sg_core_verify_table(core, &bench_table_desc[pick]) || !sg_core_set_table(core, &bench_table_desc[pick])) {
        bench_table_flags = (uint8_t)(bench_table_flags | BENCH_FLAG_STORE_CORRUPT);
        return false;
    }
    bench_active_buf = (int8_t)pick;
    stored_slot = (int8_t)pick;
    stored_seq = seq[pick];
    return true;
}

bool bench_load_stored(sg_core_t *core)
{
    stored_slot = -1;
    stored_seq = 0u;
    BENCH_EEPROM(Start)();
    return load_newest(core);
}
