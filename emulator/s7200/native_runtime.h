/* The S7-200 CPU model of emulator/s7200 (cpu.py, timers.py, memory.py) in C, for listings
 * translated by emulator/s7200/native.py. The interpreter is the reference: every rule here
 * is a transcription of it (scan cycle, timed interrupts preempting at instruction boundaries,
 * the three timer update rules, the pointer format), and tests/test_s7200_native.py compares
 * the two scan by scan. Times are integer nanoseconds as in the interpreter.
 *
 * The translated listing defines S7_EDGE_SLOTS (its EU/ED count) before including this file
 * and provides s7_ob1() and s7_int(); everything else is here.
 *
 * Size (about 750 lines): it mirrors cpu.py, timers.py and memory.py rule for rule, in their
 * order, so that a reviewer can hold the two side by side; one header keeps the static
 * functions inlinable into the translated blocks. */
#ifndef S7_NATIVE_RUNTIME_H
#define S7_NATIVE_RUNTIME_H

#include <setjmp.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define S7_MS_NS 1000000LL
#define S7_INT_QUEUE_DEPTH 8
#define S7_MAX_COUNT 32767
#define S7_STACK_MASK 0x1FFu

enum { S7_NONE = 0, S7_TON = 1, S7_TONR = 2, S7_TOF = 3 };
/* run-time errors: the Python side re-runs the interpreter, which reports them */
enum { S7_ERR_POINTER = 1, S7_ERR_CALL_DEPTH = 2 };

typedef struct {
    int64_t res_ns, val, pt, start_idx, last_ns;
    int32_t res_ms, kind, running, bit, prev_en;
} s7_timer_t;

typedef struct {
    int64_t value;
    int32_t bit, prev_up, prev_down;
} s7_counter_t;

typedef struct {
    int64_t period_ns, next_ns, gen;
    int32_t event, int_no;
} s7_event_t;

typedef struct {
    int64_t t;
    int32_t byte, mask, level;
} s7_edge_t;

typedef struct s7 {
    uint8_t I[16], Q[16], M[32], V[10240], SM[550], PI[16], PQ[16];
    uint8_t AI[64];                   /* analog input words AIW0..AIW62, read-only to the program */
    uint8_t watch[16];
    uint8_t edge_mem[S7_EDGE_SLOTS + 1];
    int32_t ac[4];
    uint32_t s;
    int64_t t, cost, prev_scan_start, scan_no, scans, interrupts_run, interrupts_lost;
    int32_t int_enabled, in_interrupt, call_depth, nev;
    int64_t gen;
    s7_event_t ev[2];                 /* in the interpreter's dict order (insertion) */
    s7_timer_t tm[256];
    s7_counter_t cnt[256];
    uint8_t timers_10ms[256];
    int32_t n_timers_10ms;
    /* input events (t_ns, byte, mask, level), sorted */
    int64_t *in_t;
    int32_t *in_byte, *in_mask, *in_level;
    int64_t n_in, in_i;
    s7_edge_t *edges;
    int64_t n_edges, cap_edges;
    int32_t err, err_line;
    const int64_t *draws;             /* this call's scan times */
    int64_t n_draws, t_end;
    jmp_buf jb;
} s7_t;

static inline void s7_ob1(s7_t *c);
static inline void s7_int(s7_t *c, int n);

static inline void s7_fail(s7_t *c, int code, int line)
{
    c->err = code;
    c->err_line = line;
    longjmp(c->jb, 1);
}

static inline int64_t s7_floordiv(int64_t a, int64_t b)
{
    int64_t q = a / b;
    return (a % b != 0 && ((a < 0) != (b < 0))) ? q - 1 : q;
}

static inline int64_t s7_max64(int64_t a, int64_t b) { return a > b ? a : b; }

/* ---- integers as the interpreter's to_signed ----------------------------------------------- */
static inline int64_t s7_sw(int64_t v) { v &= 0xFFFF; return (v & 0x8000) ? v - 0x10000 : v; }
static inline int64_t s7_sd(int64_t v) { v &= 0xFFFFFFFFLL; return (v & 0x80000000LL) ? v - 0x100000000LL : v; }

static inline int64_t s7_rb(const uint8_t *m, int a) { return m[a]; }
static inline int64_t s7_rw(const uint8_t *m, int a) { return s7_sw(((int64_t)m[a] << 8) | m[a + 1]); }
static inline int64_t s7_rd(const uint8_t *m, int a)
{
    return s7_sd(((int64_t)m[a] << 24) | ((int64_t)m[a + 1] << 16) | ((int64_t)m[a + 2] << 8) | m[a + 3]);
}
static inline void s7_wb(uint8_t *m, int a, int64_t v) { m[a] = (uint8_t)(v & 0xFF); }
static inline void s7_ww(uint8_t *m, int a, int64_t v)
{
    m[a] = (uint8_t)(((uint64_t)v >> 8) & 0xFF);
    m[a + 1] = (uint8_t)(v & 0xFF);
}
static inline void s7_wd(uint8_t *m, int a, int64_t v)
{
    m[a] = (uint8_t)(((uint64_t)v >> 24) & 0xFF);
    m[a + 1] = (uint8_t)(((uint64_t)v >> 16) & 0xFF);
    m[a + 2] = (uint8_t)(((uint64_t)v >> 8) & 0xFF);
    m[a + 3] = (uint8_t)(v & 0xFF);
}

/* Writing a byte/word to an AC changes only its low byte/word (System Manual). */
static inline void s7_wac(s7_t *c, int i, int64_t v, int64_t mask)
{
    c->ac[i] = (int32_t)s7_sd(((int64_t)c->ac[i] & ~mask) | (v & mask));
}

/* ---- pointers: area_code << 24 | byte offset (memory.py AREA_CODES) -------------------------- */
static inline uint8_t *s7_deref(s7_t *c, int64_t p, int n, int line)
{
    int64_t off = p & 0xFFFFFF;
    uint8_t *base = NULL;
    int64_t size = 0;
    switch ((p >> 24) & 0xFF) {
    case 0x01: base = c->I; size = 16; break;
    case 0x02: base = c->Q; size = 16; break;
    case 0x03: base = c->M; size = 32; break;
    case 0x04: base = c->SM; size = 550; break;
    case 0x08: base = c->V; size = 10240; break;
    default: break;
    }
    if (base == NULL || off + n > size)
        s7_fail(c, S7_ERR_POINTER, line);
    return base + off;
}

static inline int64_t s7_rind(s7_t *c, int64_t p, int n, int line)
{
    uint8_t *m = s7_deref(c, p, n, line);
    return n == 1 ? s7_rb(m, 0) : n == 2 ? s7_rw(m, 0) : s7_rd(m, 0);
}

static inline void s7_wind(s7_t *c, int64_t p, int n, int line, int64_t v)
{
    uint8_t *m = s7_deref(c, p, n, line);
    if (n == 1)
        s7_wb(m, 0, v);
    else if (n == 2)
        s7_ww(m, 0, v);
    else
        s7_wd(m, 0, v);
}

/* ---- inputs and outputs ---------------------------------------------------------------------- */
static inline void s7_sync_inputs(s7_t *c)
{
    while (c->in_i < c->n_in && c->in_t[c->in_i] <= c->t) {
        int64_t i = c->in_i++;
        if (c->in_mask[i] == 0) {
            /* an analog word written from outside: byte = area << 16 | offset (1 AI, 2 V) */
            int area = c->in_byte[i] >> 16, off = c->in_byte[i] & 0xFFFF;
            s7_ww(area == 1 ? c->AI : c->V, off, c->in_level[i]);
        } else {
            uint8_t *b = &c->PI[c->in_byte[i]];
            *b = (uint8_t)(c->in_level[i] ? (*b | c->in_mask[i]) : (*b & ~c->in_mask[i]));
        }
    }
}

static inline void s7_edge(s7_t *c, int byte, int mask, int level)
{
    if (c->n_edges == c->cap_edges) {
        int64_t cap = c->cap_edges ? 2 * c->cap_edges : 256;
        s7_edge_t *e = (s7_edge_t *)realloc(c->edges, (size_t)cap * sizeof *e);
        if (e == NULL)
            abort();
        c->edges = e;
        c->cap_edges = cap;
    }
    c->edges[c->n_edges].t = c->t;
    c->edges[c->n_edges].byte = byte;
    c->edges[c->n_edges].mask = mask;
    c->edges[c->n_edges].level = level;
    c->n_edges++;
}

static inline void s7_write_q_immediate(s7_t *c, int byte, int mask, int level)
{
    uint8_t old = c->PQ[byte];
    uint8_t now = (uint8_t)(level ? (old | mask) : (old & ~mask));
    if (now != old) {
        c->PQ[byte] = now;
        if (c->watch[byte] & mask)
            s7_edge(c, byte, mask, level != 0);
    }
}

static inline void s7_write_outputs(s7_t *c)
{
    int byte, bit;
    if (memcmp(c->Q, c->PQ, 16) == 0)
        return;
    for (byte = 0; byte < 16; byte++) {
        int diff = c->Q[byte] ^ c->PQ[byte];
        if (!diff)
            continue;
        for (bit = 0; bit < 8; bit++) {
            int mask = 1 << bit;
            if ((diff & mask) && (c->watch[byte] & mask))
                s7_edge(c, byte, mask, (c->Q[byte] & mask) != 0);
        }
    }
    memcpy(c->PQ, c->Q, 16);
}

static inline void s7_bit(uint8_t *m, int byte, int mask, int v)
{
    m[byte] = (uint8_t)(v ? (m[byte] | mask) : (m[byte] & ~mask));
}

/* SM0.4 (1 min) and SM0.5 (1 s) clocks */
static inline int s7_clock(const s7_t *c, int64_t period) { return (c->t % period) >= period / 2; }

/* SM1.0 zero, SM1.1 overflow, SM1.2 negative */
static inline void s7_sm1(s7_t *c, int64_t r, int ovf)
{
    c->SM[1] = (uint8_t)((c->SM[1] & ~0x07) | (r == 0 ? 0x01 : 0) | (ovf ? 0x02 : 0) | (r < 0 ? 0x04 : 0));
}

static inline int64_t s7_div(int64_t a, int64_t b)
{
    int64_t q = (a < 0 ? -a : a) / (b < 0 ? -b : b);
    return ((a >= 0) == (b >= 0)) ? q : -q;
}

/* ---- timers (timers.py) ---------------------------------------------------------------------- */
static inline int64_t s7_cap(const s7_timer_t *m) { return m->kind == S7_TOF ? m->pt : S7_MAX_COUNT; }

static inline int64_t s7_tvalue(s7_t *c, int n)
{
    s7_timer_t *m = &c->tm[n];
    if (m->running && m->res_ms == 1) {
        int64_t v = m->val + (s7_floordiv(c->t, S7_MS_NS) - m->start_idx);
        int64_t cap = s7_cap(m);
        if (v >= cap) {
            v = cap;
            if (m->kind == S7_TOF) {
                m->running = 0;
                m->val = cap;
                m->bit = 0;
            }
        }
        return v;
    }
    return m->val;
}

static inline int s7_tbit(s7_t *c, int n)
{
    s7_timer_t *m = &c->tm[n];
    if (m->kind == S7_TOF) {
        if (m->running)
            s7_tvalue(c, n);
        return m->bit;
    }
    if (m->kind == S7_TON || m->kind == S7_TONR) {
        if (m->res_ms == 1 && m->running)
            return s7_tvalue(c, n) >= m->pt;
        return m->bit;
    }
    return 0;
}

static inline void s7_tstart(s7_t *c, s7_timer_t *m, int64_t from)
{
    m->running = 1;
    m->val = from;
    m->start_idx = s7_floordiv(c->t, m->res_ns);
    m->last_ns = c->t;
}

static inline void s7_tupdate_bit(s7_timer_t *m)
{
    if (m->kind == S7_TOF) {
        if (m->val >= m->pt) {
            m->val = m->pt;
            m->bit = 0;
            m->running = 0;
        }
    } else {
        m->bit = m->val >= m->pt;
    }
}

static inline void s7_tscan_start(s7_t *c, s7_timer_t *m)
{
    if (m->running && m->res_ms == 10) {
        int64_t idx = s7_floordiv(c->t, m->res_ns);
        int64_t k = idx - m->start_idx;
        if (k) {
            int64_t cap = s7_cap(m);
            m->start_idx = idx;
            m->val = m->val + k < cap ? m->val + k : cap;
            s7_tupdate_bit(m);
        }
    }
}

static inline void s7_texec_update(s7_t *c, s7_timer_t *m)
{
    if (m->running && m->res_ms == 100) {
        int64_t since = s7_max64(m->last_ns, c->prev_scan_start);
        int64_t k = s7_floordiv(c->t, m->res_ns) - s7_floordiv(since, m->res_ns);
        m->last_ns = c->t;
        if (k > 0) {
            int64_t cap = s7_cap(m);
            m->val = m->val + k < cap ? m->val + k : cap;
            s7_tupdate_bit(m);
        }
    }
}

static inline void s7_ton(s7_t *c, int n, int en, int64_t pt)
{
    s7_timer_t *m = &c->tm[n];
    m->pt = pt;
    if (en) {
        if (m->running) {
            s7_texec_update(c, m);
            if (m->res_ms != 1)
                s7_tupdate_bit(m);
        } else {
            s7_tstart(c, m, 0);
            m->bit = pt <= 0;
        }
    } else if (m->running || m->val || m->bit) {
        m->running = 0;
        m->val = 0;
        m->bit = 0;
    }
}

static inline void s7_tonr(s7_t *c, int n, int en, int64_t pt)
{
    s7_timer_t *m = &c->tm[n];
    m->pt = pt;
    if (en) {
        if (!m->running) {
            if (m->val < S7_MAX_COUNT)
                s7_tstart(c, m, m->val);
        } else {
            s7_texec_update(c, m);
            if (m->res_ms != 1)
                s7_tupdate_bit(m);
        }
    } else {
        if (m->running) {
            m->val = s7_tvalue(c, n);
            m->running = 0;
        }
        s7_tupdate_bit(m);
    }
}

static inline void s7_tof(s7_t *c, int n, int en, int64_t pt)
{
    s7_timer_t *m = &c->tm[n];
    m->pt = pt;
    if (en) {
        if (m->running || m->val || !m->bit) {
            m->running = 0;
            m->val = 0;
            m->bit = 1;
        }
    } else if (m->prev_en) {
        s7_tstart(c, m, 0);
    } else if (m->running) {
        s7_texec_update(c, m);
        if (m->res_ms == 1)
            s7_tvalue(c, n);
    }
    m->prev_en = en != 0;
}

static inline void s7_treset(s7_t *c, int n)
{
    s7_timer_t *m = &c->tm[n];
    m->running = 0;
    m->val = 0;
    m->bit = 0;
    m->prev_en = 0;
}

/* MOVW to a timer writes its current value */
static inline void s7_tset(s7_t *c, int n, int64_t v)
{
    s7_timer_t *m = &c->tm[n];
    v = v < 0 ? 0 : v > S7_MAX_COUNT ? S7_MAX_COUNT : v;
    if (m->running) {
        m->start_idx = s7_floordiv(c->t, m->res_ns);
        m->last_ns = c->t;
    }
    m->val = v;
}

/* ---- counters -------------------------------------------------------------------------------- */
static inline void s7_ctu(s7_t *c, int n, int cu, int r, int64_t pv)
{
    s7_counter_t *k = &c->cnt[n];
    if (r) {
        k->value = 0;
        k->bit = 0;
    } else if (cu && !k->prev_up && k->value < S7_MAX_COUNT) {
        k->value += 1;
    }
    if (!r)
        k->bit = k->value >= pv;
    k->prev_up = cu != 0;
}

static inline void s7_ctd(s7_t *c, int n, int cd, int ld, int64_t pv)
{
    s7_counter_t *k = &c->cnt[n];
    if (ld) {
        k->value = pv;
        k->bit = 0;
    } else {
        if (cd && !k->prev_down && k->value > 0)
            k->value -= 1;
        k->bit = k->value == 0;
    }
    k->prev_down = cd != 0;
}

static inline void s7_creset(s7_t *c, int n)
{
    c->cnt[n].value = 0;
    c->cnt[n].bit = 0;
}

/* ---- timed interrupts (cpu.py) --------------------------------------------------------------- */
static inline s7_event_t *s7_find_event(s7_t *c, int event)
{
    int i;
    for (i = 0; i < c->nev; i++)
        if (c->ev[i].event == event)
            return &c->ev[i];
    return NULL;
}

static inline void s7_pop_event(s7_t *c, int event)
{
    int i;
    for (i = 0; i < c->nev; i++) {
        if (c->ev[i].event == event) {
            if (i + 1 < c->nev)
                c->ev[i] = c->ev[i + 1];
            c->nev--;
            return;
        }
    }
}

static inline void s7_attach(s7_t *c, int event, int int_no)
{
    int64_t period_ms = c->SM[event == 10 ? 34 : 35];
    s7_event_t *e;
    if (period_ms == 0) {           /* SMB34/35 = 0: the timed interrupt is not running */
        s7_pop_event(c, event);
        return;
    }
    e = s7_find_event(c, event);
    if (e == NULL)
        e = &c->ev[c->nev++];
    e->event = event;
    e->int_no = int_no;
    e->period_ns = period_ms * S7_MS_NS;
    e->next_ns = (s7_floordiv(c->t, S7_MS_NS) + period_ms) * S7_MS_NS;
    e->gen = ++c->gen;
}

static inline s7_event_t *s7_next_event(s7_t *c)
{
    if (c->nev == 2 && c->ev[1].next_ns < c->ev[0].next_ns)
        return &c->ev[1];
    return &c->ev[0];
}

static inline void s7_run_interrupt(s7_t *c, int int_no)
{
    uint32_t saved_s = c->s;
    int32_t saved_ac[4];
    memcpy(saved_ac, c->ac, sizeof saved_ac);
    c->in_interrupt = 1;
    c->interrupts_run++;
    c->s = 0;
    s7_sync_inputs(c);
    s7_int(c, int_no);
    c->s = saved_s;
    memcpy(c->ac, saved_ac, sizeof saved_ac);
    c->in_interrupt = 0;
}

static void s7_service_interrupts(s7_t *c, int64_t until)
{
    if (c->in_interrupt || !c->int_enabled)
        return;
    while (c->nev) {
        /* a copy: the routine may detach or re-attach its own event */
        s7_event_t ev = *s7_next_event(c), *still;
        int64_t late;
        if (ev.next_ns > until || !c->int_enabled)
            return;
        if (ev.next_ns > c->t)
            c->t = ev.next_ns;
        s7_run_interrupt(c, ev.int_no);
        ev.next_ns += ev.period_ns;
        late = s7_floordiv(c->t - ev.next_ns, ev.period_ns);
        if (late >= S7_INT_QUEUE_DEPTH) {
            int64_t lost = late - S7_INT_QUEUE_DEPTH + 1;
            ev.next_ns += lost * ev.period_ns;
            c->interrupts_lost += lost;
            c->SM[4] |= 0x04;       /* SM4.2: timed interrupt queue overflow */
        }
        still = s7_find_event(c, ev.event);
        if (still != NULL && still->gen == ev.gen)
            still->next_ns = ev.next_ns;
        until = s7_max64(until, c->t);
    }
}

/* One instruction's time; with a nonzero instruction time an interrupt preempts here. Out of
 * line: inlined at every instruction it doubles the compile time of a listing. */
static void s7_step(s7_t *c, int preempt)
{
    c->t += c->cost;
    if (preempt && c->int_enabled && c->nev && s7_next_event(c)->next_ns <= c->t)
        s7_service_interrupts(c, c->t);
}
#define S7_STEP(c, preempt) do { if ((c)->cost) s7_step((c), (preempt)); } while (0)

/* ---- the scan cycle -------------------------------------------------------------------------- */
static inline void s7_scan(s7_t *c, int64_t drawn)
{
    int64_t start, end;
    int i, first;
    s7_service_interrupts(c, c->t);
    start = c->t;
    c->scan_no++;
    c->scans++;
    s7_sync_inputs(c);
    memcpy(c->I, c->PI, 16);
    for (i = 0; i < c->n_timers_10ms; i++)
        s7_tscan_start(c, &c->tm[c->timers_10ms[i]]);
    first = c->scans == 1;
    c->SM[0] = (uint8_t)(0x01 | (first ? 0x02 : 0));  /* SM0.0 always on, SM0.1 first scan */
    c->s = 0;
    s7_ob1(c);
    if (first)
        c->SM[0] = 0x01;
    end = s7_max64(start + drawn, c->t);
    /* communications and diagnostics: interrupts run here, each one stretches the scan */
    while (c->int_enabled && c->nev) {
        int64_t nxt = s7_next_event(c)->next_ns, before;
        if (nxt >= end)
            break;
        before = s7_max64(c->t, nxt);
        c->t = before;
        s7_service_interrupts(c, nxt);
        end += c->t - before;
    }
    c->t = end;
    s7_write_outputs(c);
    c->prev_scan_start = start;
}

static inline int64_t s7_scans_until(s7_t *c)
{
    int64_t i;
    for (i = 0; i < c->n_draws; i++) {
        s7_scan(c, c->draws[i]);
        if (c->t >= c->t_end)
            return i + 1;
    }
    return c->n_draws;
}

/* ---- the ctypes face ------------------------------------------------------------------------- */
int64_t s7_sizeof(void);
s7_t *s7_new(int64_t cost, const int32_t *timer_kind, const int32_t *timers_10ms, int32_t n_10ms);
void s7_free(s7_t *c);
void s7_inputs(s7_t *c, int64_t n, const int64_t *t, const int32_t *byte, const int32_t *mask,
               const int32_t *level);
void s7_watch(s7_t *c, int32_t byte, int32_t mask);
int64_t s7_run(s7_t *c, const int64_t *draws, int64_t n, int64_t t_end);
void s7_state(const s7_t *c, int64_t *out);
void s7_timers(const s7_t *c, int64_t *out);
void s7_counters(const s7_t *c, int64_t *out);
uint8_t *s7_area(s7_t *c, int32_t which);
const s7_edge_t *s7_edges(const s7_t *c, int64_t *n);

int64_t s7_sizeof(void) { return (int64_t)sizeof(s7_t); }

static inline int s7_res_ms(int n)
{
    if (n == 0 || n == 32 || n == 64 || n == 96)
        return 1;
    if ((1 <= n && n <= 4) || (33 <= n && n <= 36) || (65 <= n && n <= 68) || (97 <= n && n <= 100))
        return 10;
    return 100;
}

s7_t *s7_new(int64_t cost, const int32_t *timer_kind, const int32_t *timers_10ms, int32_t n_10ms)
{
    int n;
    s7_t *c = (s7_t *)calloc(1, sizeof *c);
    if (c == NULL)
        return NULL;
    c->cost = cost;
    (void)s7_step;                  /* used by every translated instruction, even of an empty OB1 */
    for (n = 0; n < 256; n++) {
        c->tm[n].res_ms = s7_res_ms(n);
        c->tm[n].res_ns = c->tm[n].res_ms * S7_MS_NS;
        c->tm[n].kind = timer_kind[n];
        c->tm[n].pt = S7_MAX_COUNT;
    }
    for (n = 0; n < n_10ms && n < 256; n++)
        c->timers_10ms[n] = (uint8_t)timers_10ms[n];
    c->n_timers_10ms = n_10ms < 256 ? n_10ms : 256;
    return c;
}

void s7_free(s7_t *c)
{
    if (c == NULL)
        return;
    free(c->in_t);
    free(c->in_byte);
    free(c->in_mask);
    free(c->in_level);
    free(c->edges);
    free(c);
}

void s7_inputs(s7_t *c, int64_t n, const int64_t *t, const int32_t *byte, const int32_t *mask,
               const int32_t *level)
{
    size_t k = (size_t)(n > 0 ? n : 1);
    c->in_t = (int64_t *)malloc(k * sizeof *c->in_t);
    c->in_byte = (int32_t *)malloc(k * sizeof *c->in_byte);
    c->in_mask = (int32_t *)malloc(k * sizeof *c->in_mask);
    c->in_level = (int32_t *)malloc(k * sizeof *c->in_level);
    if (!c->in_t || !c->in_byte || !c->in_mask || !c->in_level)
        abort();
    if (n > 0) {
        memcpy(c->in_t, t, (size_t)n * sizeof *t);
        memcpy(c->in_byte, byte, (size_t)n * sizeof *byte);
        memcpy(c->in_mask, mask, (size_t)n * sizeof *mask);
        memcpy(c->in_level, level, (size_t)n * sizeof *level);
    }
    c->n_in = n;
    c->in_i = 0;
}

void s7_watch(s7_t *c, int32_t byte, int32_t mask)
{
    if (byte >= 0 && byte < 16)
        c->watch[byte] = (uint8_t)(c->watch[byte] | mask);
}

/* Scans with the drawn times until t_end: the number of draws used, -1 on a run-time error.
 * The arguments travel in the state: nothing local lives across the setjmp. */
int64_t s7_run(s7_t *c, const int64_t *draws, int64_t n, int64_t t_end)
{
    if (c->err)
        return -1;
    c->draws = draws;
    c->n_draws = n;
    c->t_end = t_end;
    if (setjmp(c->jb))
        return -1;
    return s7_scans_until(c);
}

void s7_state(const s7_t *c, int64_t *out)
{
    int i;
    out[0] = c->t;
    out[1] = c->scans;
    out[2] = c->interrupts_run;
    out[3] = c->interrupts_lost;
    out[4] = c->err;
    out[5] = c->err_line;
    out[6] = c->s;
    out[7] = c->int_enabled;
    out[8] = c->nev;
    for (i = 0; i < 4; i++)
        out[9 + i] = c->ac[i];
    for (i = 0; i < 2; i++) {
        out[13 + 4 * i] = i < c->nev ? c->ev[i].event : -1;
        out[14 + 4 * i] = i < c->nev ? c->ev[i].int_no : -1;
        out[15 + 4 * i] = i < c->nev ? c->ev[i].period_ns : 0;
        out[16 + 4 * i] = i < c->nev ? c->ev[i].next_ns : 0;
    }
}

void s7_timers(const s7_t *c, int64_t *out)
{
    int n;
    for (n = 0; n < 256; n++) {
        const s7_timer_t *m = &c->tm[n];
        int64_t *o = out + 8 * n;
        o[0] = m->running;
        o[1] = m->val;
        o[2] = m->pt;
        o[3] = m->start_idx;
        o[4] = m->bit;
        o[5] = m->prev_en;
        o[6] = m->last_ns;
        o[7] = m->kind;
    }
}

void s7_counters(const s7_t *c, int64_t *out)
{
    int n;
    for (n = 0; n < 256; n++) {
        out[4 * n] = c->cnt[n].value;
        out[4 * n + 1] = c->cnt[n].bit;
        out[4 * n + 2] = c->cnt[n].prev_up;
        out[4 * n + 3] = c->cnt[n].prev_down;
    }
}

uint8_t *s7_area(s7_t *c, int32_t which)
{
    switch (which) {
    case 0: return c->I;
    case 1: return c->Q;
    case 2: return c->M;
    case 3: return c->V;
    case 4: return c->SM;
    case 5: return c->PI;
    case 6: return c->PQ;
    case 7: return c->AI;
    default: return c->edge_mem;
    }
}

const s7_edge_t *s7_edges(const s7_t *c, int64_t *n)
{
    *n = c->n_edges;
    return c->edges;
}

#endif
