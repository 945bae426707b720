/*
 * cm3_pil.c - processor-in-the-loop kernel: the linked Cortex-M3 image of a rendered psoc5lp
 * tree runs in unicorn from its reset vector, with the tick interrupt raised by the timer
 * model and taken the way a Cortex-M3 takes it.
 *
 * One file, over the ~500-line guideline on purpose: the kernel is one hot path - unicorn's
 * per-block hook, the device models it calls, the exception entry/exit and the idle skip -
 * over one pil_t, and it is compiled as one translation unit so that the static functions on
 * that path inline into the hook (the per-block cost is what makes PIL affordable, issue 11).
 * The sections below (records, devices, exceptions, events, API) are its parts.
 *
 * Compiled at run time by emulator/targets/cortexm3.py against the unicorn library the Python
 * binding loaded, and driven through ctypes. Everything that happens per basic block or per
 * interrupt is here, in C: a Python callback per block costs ~0.8 us (issue 11), which is
 * more than the whole tick ISR takes to emulate.
 *
 * What it models:
 *   time       one cycle per executed Thumb-2 instruction (counted per basic block, 16/32-bit
 *              told apart by the first halfword, exactly as shapegen.firmware.cortexm3 counts),
 *              plus the exception entry (12 cycles), return (10) and tail-chain (6) latencies
 *              of the Cortex-M3 TRM with zero-wait-state memory. No pipeline, no bus stalls.
 *   interrupt  the timer raises its terminal count (TC) at the cycles the schedule gives,
 *              relative to the instant the image starts the timer (Timer_Start); TC is a
 *              sticky status bit cleared by reading the status register, and the interrupt
 *              line follows it (level): an ISR that does not read the status re-pends on
 *              return. The NVIC has one pending bit: a raise while it is already set is lost
 *              and counted. Entry is taken at a basic-block boundary when the line is enabled
 *              in NVIC ISER and PRIMASK is clear: the 8-word frame (r0-r3, r12, lr, pc, xPSR;
 *              8-byte aligned, xPSR bit 9 on realignment) is pushed on the MSP, LR =
 *              EXC_RETURN 0xFFFFFFF9, PC = the vector in the table VTOR points at (the one
 *              isr_StartEx filled in). The ISR's return to EXC_RETURN unstacks the frame.
 *   idle       when the main loop comes back to the same block of main() with the same
 *              registers and the same .data/.bss, and nothing outside the CPU changed in
 *              between (no raise, no received byte, no peripheral write), every further pass
 *              is the same: its cycles are skipped up to the next event. This is what makes
 *              a 64 MHz core with a 1 ms tick cheap to run.
 *   devices    the register stand-ins of firmware_templates/psoc5lp/cm3/project.h: pins
 *              (DR/PS per port), the timer (STATUS/PERIOD/CONTROL), the UART (RXDATA,
 *              RXCOUNT, RXSTS, TXDATA; bytes arrive at given cycles into a 128-byte buffer,
 *              as the UART component's RX interrupt would store them) and the 2 KB EEPROM.
 */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <unicorn/unicorn.h>
#include "cm3_thumb.h"

#define EXC_RETURN_THREAD_MSP 0xFFFFFFF9u
#define EXIT_PC 0xFFFFFFF8u
#define ENTRY_CYCLES 12u
#define RETURN_CYCLES 10u
#define TAILCHAIN_CYCLES 6u

#define SCS_VTOR 0xE000ED08u
#define NVIC_ISER 0xE000E100u
#define PINS_BASE 0x40005000u
#define PIN_DR0 0x100u          /* CYREG_PRT0_DR - PINS_BASE; 16 bytes per port */
#define DEV_BASE 0x40006000u
#define EE_BASE 0x40008000u
#define EE_SIZE 2048u
#define RX_BUFFER 128u
#define MAX_PINS 16u
#define CODE_CACHE_BYTES (256u * 1024u)
#define FLASH_BASE 0x00000000u
#define FLASH_SIZE (256u * 1024u)
#define RAM_BASE 0x1FFF8000u
#define RAM_SIZE (64u * 1024u)
#define SCS_BASE 0xE000E000u
#define SCS_SIZE 0x1000u
#define MAX_SNAPSHOT (64u * 1024u)

enum { STOP_END = 0, STOP_STORM = 1, STOP_FAULT = 2, STOP_HUNG_ISR = 3, STOP_NO_VECTOR = 4,
       STOP_BOOT = 5 };

#define PROBE_SLOTS 4

typedef struct {
    int valid, mem_valid;
    uint32_t addr;
    uint64_t version;
    uint32_t regs[16];
    uint8_t *snap;
} probe_slot_t;

typedef struct {
    uc_engine *uc;
    uc_hook block_hook;
    /* flash, SRAM and the system control space are host memory mapped into unicorn: the
     * kernel reads code, pushes exception frames and compares the idle state without a
     * unicorn call (uc_mem_write would also invalidate translations and slow the stores) */
    uint8_t *flash, *ram, *scs, *pins;
    uint8_t last_out;
    /* configuration */
    uint32_t main_lo, main_hi;           /* main(): where the idle pass is looked for */
    uint32_t data_lo, data_hi;           /* .data + .bss: the state compared for idleness */
    uint32_t irq;
    uint8_t in_pin[4];                   /* pin index of input bits 1, 2, 4, 8 */
    uint8_t out_pin[3];                  /* pin index of run, dir_fwd, dir_rev */
    uint32_t n_pins;
    /* schedule: raise k at timer_start + rel[k]; after the table, every `period` cycles */
    uint32_t n_sched;
    uint64_t *sched_rel;
    uint8_t *sched_in;
    uint64_t period;
    uint64_t isr_limit;                  /* an ISR running longer than this is hung */
    /* machine state */
    uint32_t pc;
    uint64_t cycles, instructions;
    uint64_t main_instr, isr_instr, idle_cycles, overhead_cycles;
    int timer_on, timer_started;
    uint64_t timer_start;
    uint32_t timer_period_reg;
    uint8_t timer_control;
    uint32_t raise_k;                    /* next raise */
    uint64_t next_raise;                 /* absolute cycle of raise_k */
    uint64_t raises, lost;
    uint8_t tc;                          /* timer status TC (sticky) */
    int pending;
    int32_t pending_req;                 /* raise index that set the pending bit; -1 = level */
    uint64_t pending_cycle;
    int in_isr;
    int32_t cur_req;
    uint64_t cur_req_cycle;
    uint64_t isr_start_cycle, isr_start_instr;
    int just_returned;
    uint64_t entries;
    uint8_t inputs;
    /* per-ISR records */
    uint32_t n_isr, cap_isr;
    uint32_t *isr_n_instr, *isr_n_cycles;
    /* output edges */
    uint32_t n_edges, cap_edges;
    int32_t *edge_req;
    uint64_t *edge_cycle;
    uint8_t *edge_bits;
    /* UART */
    uint8_t rx[RX_BUFFER];
    uint32_t rx_head, rx_len;
    uint8_t rx_latch, rx_sts;
    uint64_t rx_overflows;
    uint32_t q_n, q_cap, q_head;         /* bytes on the wire: (arrival rel. timer start, byte) */
    uint64_t *q_rel;
    uint8_t *q_byte;
    uint32_t tx_n, tx_cap;
    uint8_t *tx;
    /* EEPROM */
    uint8_t ee[EE_SIZE];
    int ee_dirty;
    /* idle detection */
    uint64_t version;                    /* bumped by everything outside the CPU */
    probe_slot_t slot[PROBE_SLOTS];
    int slot_next;
    uint8_t *scratch;
    uint32_t snap_len;
    int idle;
    uint64_t next_event, end_abs, end_rel, boot_limit;
    uc_hook intr_hook;
    int intr_fault;                      /* an exception other than the ISR's return */
    /* code cost cache (flash) */
    uint16_t *cost_size, *cost_n;
    /* faults */
    int uc_err;
    uint32_t fault_pc;
    uint64_t storm_slack;
    uint64_t dbg[4];
} pil_t;

static const int REGS16[16] = {
    UC_ARM_REG_R0, UC_ARM_REG_R1, UC_ARM_REG_R2, UC_ARM_REG_R3, UC_ARM_REG_R4, UC_ARM_REG_R5,
    UC_ARM_REG_R6, UC_ARM_REG_R7, UC_ARM_REG_R8, UC_ARM_REG_R9, UC_ARM_REG_R10, UC_ARM_REG_R11,
    UC_ARM_REG_R12, UC_ARM_REG_SP, UC_ARM_REG_LR, UC_ARM_REG_XPSR
};

static uint32_t block_cost(pil_t *p, uint64_t addr, uint32_t size)
{
    uint8_t buf[4096];
    uint32_t n;
    if (addr < CODE_CACHE_BYTES && p->cost_size[addr >> 1] == size && size != 0u) {
        return p->cost_n[addr >> 1];
    }
    if (size > sizeof buf) {
        size = sizeof buf;
    }
    if (addr + size <= FLASH_SIZE) {
        n = cm3_thumb_count(p->flash + addr, size);
    } else if (uc_mem_read(p->uc, addr, buf, size) == UC_ERR_OK) {
        n = cm3_thumb_count(buf, size);
    } else {
        return 0u;
    }
    if (addr < CODE_CACHE_BYTES && size < 0xFFFFu) {
        p->cost_size[addr >> 1] = (uint16_t)size;
        p->cost_n[addr >> 1] = (uint16_t)n;
    }
    return n;
}

/* A main-loop block seen again with the same registers, nothing external changed, and the same
 * .data/.bss as at its previous visit: the loop is at a fixed point. Registers are compared
 * first; the memory is read only once they agree (a third visit confirms). A few blocks of
 * main() are tracked, since a loop passes several. */
static void probe(pil_t *p, uint64_t addr)
{
    uint32_t regs[16];
    void *ptrs[16];
    int i;
    probe_slot_t *s = NULL;
    for (i = 0; i < 16; i++) {
        ptrs[i] = &regs[i];
    }
    for (i = 0; i < PROBE_SLOTS; i++) {
        if (p->slot[i].valid && p->slot[i].addr == (uint32_t)addr) {
            s = &p->slot[i];
            break;
        }
    }
    uc_reg_read_batch(p->uc, (int *)REGS16, ptrs, 16);
    {
        const uint8_t *now = p->ram + (p->data_lo - RAM_BASE);
        const uint8_t *pins = p->pins + PIN_DR0;
        uint32_t pin_len = 16u * p->n_pins;
        if (s != NULL && s->version == p->version && memcmp(regs, s->regs, sizeof regs) == 0
            && memcmp(now, s->snap, p->snap_len) == 0 && memcmp(pins, s->snap + p->snap_len, pin_len) == 0) {
            p->idle = 1;
            return;
        }
        if (s == NULL) {
            s = &p->slot[p->slot_next];
            p->slot_next = (p->slot_next + 1) % PROBE_SLOTS;
            s->valid = 1;
            s->addr = (uint32_t)addr;
        }
        s->version = p->version;
        memcpy(s->regs, regs, sizeof regs);
        memcpy(s->snap, now, p->snap_len);
        memcpy(s->snap + p->snap_len, pins, pin_len);
    }
}

static void service(pil_t *p, uint64_t addr, uint32_t n);

static void on_block(uc_engine *uc, uint64_t addr, uint32_t size, void *user)
{
    pil_t *p = (pil_t *)user;
    uint32_t n = block_cost(p, addr, size);
    (void)uc;
    p->cycles += n;
    p->instructions += n;
    p->just_returned = 0;
    if (p->in_isr) {
        p->isr_instr += n;
    } else {
        p->main_instr += n;
        if (addr >= p->main_lo && addr < p->main_hi) {
            probe(p, addr);
        }
    }
    if (p->idle || p->cycles >= p->next_event) {
        service(p, addr, n);
    }
}

/* ---- records ------------------------------------------------------------------------- */

static int grow(void **ptr, uint32_t *cap, uint32_t need, size_t elem)
{
    if (need <= *cap) {
        return 1;
    }
    {
        uint32_t c = (*cap != 0u) ? *cap : 1024u;
        void *q;
        while (c < need) {
            c *= 2u;
        }
        q = realloc(*ptr, (size_t)c * elem);
        if (q == NULL) {
            return 0;
        }
        *ptr = q;
        *cap = c;
    }
    return 1;
}

static uint8_t out_bits(const pil_t *p)
{
    const uint8_t *dr = p->pins + PIN_DR0;
    return (uint8_t)((dr[16u * p->out_pin[0]] & 1u) | ((dr[16u * p->out_pin[1]] & 1u) << 1)
                     | ((dr[16u * p->out_pin[2]] & 1u) << 2));
}

static void record_edge(pil_t *p)
{
    uint32_t need = p->n_edges + 1u, cap;
    cap = p->cap_edges;
    if (!grow((void **)&p->edge_req, &cap, need, sizeof(int32_t))) return;
    cap = p->cap_edges;
    if (!grow((void **)&p->edge_cycle, &cap, need, sizeof(uint64_t))) return;
    cap = p->cap_edges;
    if (!grow((void **)&p->edge_bits, &cap, need, sizeof(uint8_t))) return;
    p->cap_edges = cap;
    p->edge_req[p->n_edges] = p->in_isr ? p->cur_req : -2;
    p->edge_cycle[p->n_edges] = p->in_isr ? p->cur_req_cycle : p->cycles;
    p->edge_bits[p->n_edges] = p->last_out;
    p->n_edges++;
}

/* ---- devices ------------------------------------------------------------------------- */

/* Pins are plain memory (port DR/PS registers, 16 bytes per port): the kernel writes the
 * input pins' PS from the operator's levels and reads the output pins' DR back after every
 * ISR and whenever the main loop is interrupted, so a pin costs the firmware a plain load or
 * store, as on the part. */
static void sync_inputs(pil_t *p)
{
    int b;
    for (b = 0; b < 4; b++) {
        p->pins[PIN_DR0 + 16u * p->in_pin[b] + 1u] = (uint8_t)((p->inputs >> b) & 1u);
    }
}

static void check_outputs(pil_t *p)
{
    uint8_t now = out_bits(p);
    int k;
    if (now != p->last_out) {
        for (k = 0; k < 3; k++) {        /* an output's pin state is what it drives */
            p->pins[PIN_DR0 + 16u * p->out_pin[k] + 1u] = (uint8_t)((now >> k) & 1u);
        }
        p->last_out = now;
        record_edge(p);
        p->version++;
    }
}

static uint64_t sched_rel(const pil_t *p, uint32_t k)
{
    if (k < p->n_sched) {
        return p->sched_rel[k];
    }
    if (p->period == 0u) {
        return UINT64_MAX;
    }
    return ((p->n_sched != 0u) ? p->sched_rel[p->n_sched - 1u] : 0u)
           + (uint64_t)(k + 1u - p->n_sched) * p->period;
}

static void set_next_raise(pil_t *p)
{
    uint64_t rel = sched_rel(p, p->raise_k);
    p->next_raise = (rel == UINT64_MAX || !p->timer_on) ? UINT64_MAX : p->timer_start + rel;
}

static uint8_t dev_byte_read(pil_t *p, uint32_t o)
{
    switch (o) {
    case 0x400u: {                        /* Timer STATUS: TC, cleared by the read */
        uint8_t v = p->tc;
        if (p->tc != 0u) {
            p->tc = 0u;
            p->version++;
        }
        return v;
    }
    case 0x404u: case 0x405u: case 0x406u: case 0x407u:
        return (uint8_t)(p->timer_period_reg >> (8u * (o - 0x404u)));
    case 0x408u:
        return p->timer_control;
    case 0x410u:                          /* RXDATA: the byte RXCOUNT's decrement consumed */
        return p->rx_latch;
    case 0x411u:
        return (uint8_t)p->rx_len;
    case 0x412u: {                        /* RXSTS: sticky error bits, cleared by the read */
        uint8_t v = p->rx_sts;
        if (v != 0u) {
            p->rx_sts = 0u;
            p->version++;
        }
        return v;
    }
    default:
        return 0u;
    }
}

static void dev_byte_write(pil_t *p, uint32_t o, uint8_t b)
{
    switch (o) {
    case 0x404u: case 0x405u: case 0x406u: case 0x407u: {
        uint32_t sh = 8u * (o - 0x404u);
        p->timer_period_reg = (p->timer_period_reg & ~(0xFFu << sh)) | ((uint32_t)b << sh);
        break;
    }
    case 0x408u:                          /* CONTROL: the timer counts while non-zero */
        p->timer_control = b;
        if (b != 0u && !p->timer_on) {
            p->timer_on = 1;
            if (!p->timer_started) {
                p->timer_started = 1;
                p->timer_start = p->cycles;
            }
            set_next_raise(p);
            p->next_event = 0u;           /* the schedule changed: back to pil_run */
        } else if (b == 0u) {
            p->timer_on = 0;
            p->next_raise = UINT64_MAX;
        }
        break;
    case 0x411u:                          /* RXCOUNT lowered: that many bytes consumed */
        while (p->rx_len > b) {
            p->rx_latch = p->rx[p->rx_head];
            p->rx_head = (p->rx_head + 1u) % RX_BUFFER;
            p->rx_len--;
        }
        break;
    case 0x412u:
        p->rx_sts = b;
        break;
    case 0x413u: {
        uint32_t cap = p->tx_cap;
        if (grow((void **)&p->tx, &cap, p->tx_n + 1u, 1u)) {
            p->tx_cap = cap;
            p->tx[p->tx_n++] = b;
        }
        break;
    }
    default:
        break;
    }
    p->version++;
}

static uint64_t dev_read(uc_engine *uc, uint64_t off, unsigned size, void *user)
{
    uint64_t v = 0;
    unsigned k;
    (void)uc;
    for (k = 0; k < size; k++) {
        v |= (uint64_t)dev_byte_read((pil_t *)user, (uint32_t)(off + k)) << (8u * k);
    }
    return v;
}

static void dev_write(uc_engine *uc, uint64_t off, unsigned size, uint64_t value, void *user)
{
    unsigned k;
    (void)uc;
    for (k = 0; k < size; k++) {
        dev_byte_write((pil_t *)user, (uint32_t)(off + k), (uint8_t)(value >> (8u * k)));
    }
}

static uint64_t ee_read(uc_engine *uc, uint64_t off, unsigned size, void *user)
{
    pil_t *p = (pil_t *)user;
    uint64_t v = 0;
    unsigned k;
    (void)uc;
    for (k = 0; k < size; k++) {
        if (off + k < EE_SIZE) {
            v |= (uint64_t)p->ee[off + k] << (8u * k);
        }
    }
    return v;
}

static void ee_write(uc_engine *uc, uint64_t off, unsigned size, uint64_t value, void *user)
{
    pil_t *p = (pil_t *)user;
    unsigned k;
    (void)uc;
    for (k = 0; k < size; k++) {
        if (off + k < EE_SIZE) {
            p->ee[off + k] = (uint8_t)(value >> (8u * k));
        }
    }
    p->ee_dirty = 1;
    p->version++;
}

/* ---- exceptions ---------------------------------------------------------------------- */

static uint8_t *host_ptr(pil_t *p, uint32_t a, uint32_t n)
{
    if (a >= RAM_BASE && a - RAM_BASE + n <= RAM_SIZE) {
        return p->ram + (a - RAM_BASE);
    }
    if (a >= SCS_BASE && a - SCS_BASE + n <= SCS_SIZE) {
        return p->scs + (a - SCS_BASE);
    }
    if (a + n <= FLASH_SIZE && a + n >= a) {
        return p->flash + a;
    }
    return NULL;
}

static int rd32(pil_t *p, uint32_t a, uint32_t *v)
{
    uint8_t *h = host_ptr(p, a, 4u);
    if (h == NULL) {
        return uc_mem_read(p->uc, a, v, 4) == UC_ERR_OK;
    }
    memcpy(v, h, 4);
    return 1;
}

static int can_enter(pil_t *p)
{
    uint32_t iser = 0u, primask = 0u;
    if (!rd32(p, NVIC_ISER + 4u * (p->irq >> 5), &iser) || ((iser >> (p->irq & 31u)) & 1u) == 0u) {
        return 0;
    }
    uc_reg_read(p->uc, UC_ARM_REG_PRIMASK, &primask);
    return (primask & 1u) == 0u;
}

static int enter(pil_t *p)
{
    uint32_t r[16];
    void *ptrs[16];
    uint32_t frame[8], sp, vtor = 0u, vec = 0u, lr = EXC_RETURN_THREAD_MSP;
    int i, realign;
    for (i = 0; i < 16; i++) {
        ptrs[i] = &r[i];
    }
    uc_reg_read_batch(p->uc, (int *)REGS16, ptrs, 16);
    if (!rd32(p, SCS_VTOR, &vtor) || !rd32(p, vtor + 4u * (16u + p->irq), &vec) || (vec & 1u) == 0u) {
        p->fault_pc = vec;
        return STOP_NO_VECTOR;
    }
    sp = r[13] - 32u;
    realign = (sp & 4u) != 0u;
    if (realign) {
        sp -= 4u;
    }
    frame[0] = r[0]; frame[1] = r[1]; frame[2] = r[2]; frame[3] = r[3];
    frame[4] = r[12]; frame[5] = r[14]; frame[6] = p->pc;
    frame[7] = (r[15] & ~(1u << 9) & ~0x1FFu) | (realign ? (1u << 9) : 0u) | (1u << 24);
    {
        uint8_t *h = host_ptr(p, sp, sizeof frame);
        if (h == NULL || sp < RAM_BASE) {     /* the stack left the SRAM: a bus fault */
            p->fault_pc = p->pc;
            return STOP_FAULT;
        }
        memcpy(h, frame, sizeof frame);
    }
    uc_reg_write(p->uc, UC_ARM_REG_SP, &sp);
    uc_reg_write(p->uc, UC_ARM_REG_LR, &lr);
    if (p->just_returned) {
        /* tail-chaining: the previous return's unstacking and this entry's stacking merge */
        p->cycles -= RETURN_CYCLES;
        p->overhead_cycles -= RETURN_CYCLES;
        p->isr_start_cycle = p->cycles;
        p->cycles += TAILCHAIN_CYCLES;
        p->overhead_cycles += TAILCHAIN_CYCLES;
    } else {
        p->isr_start_cycle = p->cycles;
        p->cycles += ENTRY_CYCLES;
        p->overhead_cycles += ENTRY_CYCLES;
    }
    p->pc = vec & ~1u;
    vec |= 1u;
    uc_reg_write(p->uc, UC_ARM_REG_PC, &vec);
    p->in_isr = 1;
    p->cur_req = p->pending_req;
    p->cur_req_cycle = p->pending_cycle;
    p->pending = 0;
    p->isr_start_instr = p->isr_instr;
    p->entries++;
    p->version++;
    return -1;
}

static int leave(pil_t *p)
{
    uint32_t frame[8], sp, xpsr;
    uint32_t a;
    uc_reg_read(p->uc, UC_ARM_REG_SP, &sp);
    {
        uint8_t *h = host_ptr(p, sp, sizeof frame);
        if (h == NULL || sp < RAM_BASE) {
            p->fault_pc = EXIT_PC;
            return STOP_FAULT;
        }
        memcpy(frame, h, sizeof frame);
    }
    sp += 32u + (((frame[7] >> 9) & 1u) ? 4u : 0u);
    uc_reg_write(p->uc, UC_ARM_REG_R0, &frame[0]);
    uc_reg_write(p->uc, UC_ARM_REG_R1, &frame[1]);
    uc_reg_write(p->uc, UC_ARM_REG_R2, &frame[2]);
    uc_reg_write(p->uc, UC_ARM_REG_R3, &frame[3]);
    uc_reg_write(p->uc, UC_ARM_REG_R12, &frame[4]);
    uc_reg_write(p->uc, UC_ARM_REG_LR, &frame[5]);
    uc_reg_write(p->uc, UC_ARM_REG_SP, &sp);
    xpsr = frame[7] & ~0x1FFu & ~(1u << 9);
    uc_reg_write(p->uc, UC_ARM_REG_XPSR, &xpsr);
    p->pc = frame[6] & ~1u;
    p->cycles += RETURN_CYCLES;
    p->overhead_cycles += RETURN_CYCLES;
    a = p->n_isr;
    {
        uint32_t cap = p->cap_isr;
        if (grow((void **)&p->isr_n_instr, &cap, a + 1u, sizeof(uint32_t))) {
            cap = p->cap_isr;
            if (grow((void **)&p->isr_n_cycles, &cap, a + 1u, sizeof(uint32_t))) {
                p->cap_isr = cap;
                p->isr_n_instr[a] = (uint32_t)(p->isr_instr - p->isr_start_instr);
                p->isr_n_cycles[a] = (uint32_t)(p->cycles - p->isr_start_cycle);
                p->n_isr = a + 1u;
            }
        }
    }
    check_outputs(p);
    p->in_isr = 0;
    p->just_returned = 1;
    if (p->tc != 0u && !p->pending) {     /* the line is still asserted: pended again */
        p->pending = 1;
        p->pending_req = -1;
        p->pending_cycle = p->cycles;
    }
    p->version++;
    return -1;
}

static void deliver(pil_t *p)
{
    while (p->next_raise <= p->cycles) {
        uint32_t k = p->raise_k;
        if (k < p->n_sched && p->inputs != p->sched_in[k]) {
            p->inputs = p->sched_in[k];
            sync_inputs(p);
        }
        p->tc = 1u;
        p->raises++;
        if (p->pending) {
            p->lost++;
        } else {
            p->pending = 1;
            p->pending_req = (int32_t)k;
            p->pending_cycle = p->next_raise;
        }
        p->raise_k++;
        set_next_raise(p);
        p->version++;
    }
    while (p->timer_started && p->q_head < p->q_n && p->timer_start + p->q_rel[p->q_head] <= p->cycles) {
        if (p->rx_len < RX_BUFFER) {
            p->rx[(p->rx_head + p->rx_len) % RX_BUFFER] = p->q_byte[p->q_head];
            p->rx_len++;
        } else {
            p->rx_sts |= 0x80u;               /* UART_RX_STS_SOFT_BUFF_OVER */
            p->rx_overflows++;
        }
        p->q_head++;
        p->version++;
    }
    if (p->q_head == p->q_n) {
        p->q_head = p->q_n = 0u;
    }
}

/* ---- events inside the emulation ------------------------------------------------------
 * The tick interrupt is taken, and the ISR returns, without leaving uc_emu_start: the block
 * hook enters the ISR in front of the block it was called for (which has not executed yet:
 * its cost is taken back and its address is the stacked return address), and the interrupt
 * hook sees the ISR's return to EXC_RETURN (a fetch from the execute-never system region)
 * and unstacks. pil_run's loop only handles what needs a stop: the end, faults, storms. */

static int storm(const pil_t *p)
{
    return p->entries > 2u * p->raises + p->storm_slack;
}

static uint64_t compute_next(const pil_t *p)
{
    uint64_t next = p->next_raise;
    if (p->timer_started && p->q_head < p->q_n && p->timer_start + p->q_rel[p->q_head] < next) {
        next = p->timer_start + p->q_rel[p->q_head];
    }
    return (p->end_abs < next) ? p->end_abs : next;
}

static void update_end(pil_t *p)
{
    p->end_abs = p->timer_started ? p->timer_start + p->end_rel : p->boot_limit;
}

static void service(pil_t *p, uint64_t addr, uint32_t n)
{
    int was_idle = p->idle;
    p->idle = 0;
    update_end(p);
    if (!p->in_isr) {
        check_outputs(p);
    }
    if (was_idle) {                       /* the loop spins until the next event */
        p->cycles -= n;
        p->instructions -= n;
        p->main_instr -= n;
        if (p->next_event > p->cycles) {
            p->idle_cycles += p->next_event - p->cycles;
            p->cycles = p->next_event;
        }
    }
    deliver(p);
    if (!p->in_isr && p->pending && p->cycles < p->end_abs && !storm(p) && can_enter(p)) {
        if (!was_idle) {
            p->cycles -= n;
            p->instructions -= n;
            p->main_instr -= n;
        }
        p->pc = (uint32_t)addr;
        if (enter(p) >= 0) {
            uc_emu_stop(p->uc);
        }
        p->next_event = compute_next(p);
        return;
    }
    if (was_idle) {                       /* nothing to take: the block runs after all */
        p->cycles += n;
        p->instructions += n;
        p->main_instr += n;
    }
    p->next_event = compute_next(p);
    if (p->cycles >= p->end_abs || storm(p) || was_idle
        || (p->in_isr && p->isr_limit != 0u && p->cycles - p->isr_start_cycle > p->isr_limit)) {
        uc_emu_stop(p->uc);
    }
}

static void on_intr(uc_engine *uc, uint32_t intno, void *user)
{
    pil_t *p = (pil_t *)user;
    uint32_t pc = 0u;
    uc_reg_read(uc, UC_ARM_REG_PC, &pc);
    if (p->in_isr && pc == EXIT_PC) {
        if (leave(p) >= 0) {
            p->intr_fault = -1;
            uc_emu_stop(uc);
            return;
        }
        deliver(p);
        if (p->pending && p->cycles < p->end_abs && !storm(p) && can_enter(p)) {
            if (enter(p) >= 0) {
                uc_emu_stop(uc);
            }
        } else {
            uint32_t ret = p->pc | 1u;
            uc_reg_write(uc, UC_ARM_REG_PC, &ret);
        }
        p->next_event = compute_next(p);
        if (p->cycles >= p->end_abs || storm(p)) {
            uc_emu_stop(uc);
        }
        return;
    }
    p->intr_fault = (int)intno;
    p->fault_pc = pc;
    uc_emu_stop(uc);
}

/* ---- API ----------------------------------------------------------------------------- */

void *pil_new(uc_engine *uc, uint32_t main_lo, uint32_t main_hi, uint32_t data_lo, uint32_t data_hi,
              uint32_t irq, uint32_t n_pins, const uint8_t *in_pin, const uint8_t *out_pin);
void pil_free(void *h);
void pil_reset(void *h);
void pil_set_schedule(void *h, uint32_t n, const uint64_t *rel, const uint8_t *inputs,
                      uint64_t period, uint64_t isr_limit);
void pil_set_inputs(void *h, uint8_t bits);
int pil_rx_queue(void *h, uint64_t rel, const uint8_t *bytes, uint32_t n);
int pil_run(void *h, uint64_t end_rel, uint64_t boot_limit);
void pil_stats(void *h, uint64_t *out);
uint32_t pil_take_isr(void *h, uint32_t *instr, uint32_t *cycles, uint32_t max);
uint32_t pil_take_edges(void *h, int32_t *req, uint64_t *cycle, uint8_t *bits, uint32_t max);
uint32_t pil_take_tx(void *h, uint8_t *buf, uint32_t max);
uint8_t *pil_eeprom(void *h);
int pil_eeprom_dirty(void *h);
uint32_t pil_block_count(const uint8_t *code, uint32_t size);
uint8_t pil_out_bits(void *h);
void pil_rx_drop(void *h, uint32_t n);

void *pil_new(uc_engine *uc, uint32_t main_lo, uint32_t main_hi, uint32_t data_lo, uint32_t data_hi,
              uint32_t irq, uint32_t n_pins, const uint8_t *in_pin, const uint8_t *out_pin)
{
    pil_t *p = (pil_t *)calloc(1, sizeof *p);
    uint32_t sp_pc[2];
    int i;
    if (p == NULL) {
        return NULL;
    }
    p->uc = uc;
    p->main_lo = main_lo;
    p->main_hi = main_hi;
    p->data_lo = data_lo;
    p->data_hi = data_hi;
    p->snap_len = (data_hi > data_lo && data_hi - data_lo <= MAX_SNAPSHOT) ? data_hi - data_lo : 0u;
    p->irq = irq;
    p->n_pins = (n_pins < MAX_PINS) ? n_pins : MAX_PINS;
    memcpy(p->in_pin, in_pin, 4);
    memcpy(p->out_pin, out_pin, 3);
    for (i = 0; i < PROBE_SLOTS; i++) {
        p->slot[i].snap = (uint8_t *)malloc(p->snap_len + 16u * MAX_PINS + 1u);
        if (p->slot[i].snap == NULL) {
            pil_free(p);
            return NULL;
        }
    }
    p->scratch = (uint8_t *)malloc(p->snap_len + 1u);
    p->flash = (uint8_t *)calloc(FLASH_SIZE, 1);
    p->ram = (uint8_t *)calloc(RAM_SIZE, 1);
    p->scs = (uint8_t *)calloc(SCS_SIZE, 1);
    p->pins = (uint8_t *)calloc(0x1000, 1);
    p->cost_size = (uint16_t *)calloc(CODE_CACHE_BYTES / 2u, sizeof(uint16_t));
    p->cost_n = (uint16_t *)calloc(CODE_CACHE_BYTES / 2u, sizeof(uint16_t));
    p->next_raise = UINT64_MAX;
    p->pending_req = -1;
    p->storm_slack = 1000u;
    memset(p->ee, 0x00, sizeof p->ee);    /* erased, as the host stub's EEPROM */
    if (p->scratch == NULL || p->flash == NULL || p->ram == NULL || p->scs == NULL
        || data_lo < RAM_BASE || data_hi > RAM_BASE + RAM_SIZE
        || uc_mem_map_ptr(uc, FLASH_BASE, FLASH_SIZE, UC_PROT_ALL, p->flash) != UC_ERR_OK
        || uc_mem_map_ptr(uc, RAM_BASE, RAM_SIZE, UC_PROT_ALL, p->ram) != UC_ERR_OK
        || uc_mem_map_ptr(uc, SCS_BASE, SCS_SIZE, UC_PROT_ALL, p->scs) != UC_ERR_OK
        || p->pins == NULL
        || uc_mem_map_ptr(uc, PINS_BASE, 0x1000, UC_PROT_READ | UC_PROT_WRITE, p->pins) != UC_ERR_OK || p->cost_size == NULL || p->cost_n == NULL
        || uc_hook_add(uc, &p->block_hook, UC_HOOK_BLOCK, (void *)on_block, p, 1, 0) != UC_ERR_OK
        || uc_hook_add(uc, &p->intr_hook, UC_HOOK_INTR, (void *)on_intr, p, 1, 0) != UC_ERR_OK
        || uc_mmio_map(uc, DEV_BASE, 0x1000, dev_read, p, dev_write, p) != UC_ERR_OK
        || uc_mmio_map(uc, EE_BASE, 0x1000, ee_read, p, ee_write, p) != UC_ERR_OK) {
        pil_free(p);
        return NULL;
    }
    (void)sp_pc;
    return p;
}

/* Power-on reset, once the image is in flash: SP and PC from the vector table at 0. */
void pil_reset(void *h)
{
    pil_t *p = (pil_t *)h;
    uint32_t sp = 0u, pc = 0u;
    rd32(p, 0u, &sp);
    rd32(p, 4u, &pc);
    uc_reg_write(p->uc, UC_ARM_REG_SP, &sp);
    p->pc = pc & ~1u;
}

void pil_free(void *h)
{
    pil_t *p = (pil_t *)h;
    int i;
    if (p == NULL) {
        return;
    }
    if (p->block_hook != 0u) {
        uc_hook_del(p->uc, p->block_hook);
    }
    if (p->intr_hook != 0u) {
        uc_hook_del(p->uc, p->intr_hook);
    }
    if (p->flash != NULL) uc_mem_unmap(p->uc, FLASH_BASE, FLASH_SIZE);
    if (p->ram != NULL) uc_mem_unmap(p->uc, RAM_BASE, RAM_SIZE);
    if (p->scs != NULL) uc_mem_unmap(p->uc, SCS_BASE, SCS_SIZE);
    if (p->pins != NULL) uc_mem_unmap(p->uc, PINS_BASE, 0x1000);
    free(p->flash); free(p->ram); free(p->scs); free(p->pins);
    free(p->sched_rel); free(p->sched_in);
    free(p->isr_n_instr); free(p->isr_n_cycles);
    free(p->edge_req); free(p->edge_cycle); free(p->edge_bits);
    free(p->q_rel); free(p->q_byte); free(p->tx);
    for (i = 0; i < PROBE_SLOTS; i++) {
        free(p->slot[i].snap);
    }
    free(p->scratch); free(p->cost_size); free(p->cost_n);
    free(p);
}

void pil_set_schedule(void *h, uint32_t n, const uint64_t *rel, const uint8_t *inputs,
                      uint64_t period, uint64_t isr_limit)
{
    pil_t *p = (pil_t *)h;
    free(p->sched_rel);
    free(p->sched_in);
    p->sched_rel = (uint64_t *)malloc(((size_t)n + 1u) * sizeof(uint64_t));
    p->sched_in = (uint8_t *)malloc((size_t)n + 1u);
    if (n != 0u) {
        memcpy(p->sched_rel, rel, (size_t)n * sizeof(uint64_t));
        memcpy(p->sched_in, inputs, n);
    }
    p->n_sched = n;
    p->period = period;
    p->isr_limit = isr_limit;
    set_next_raise(p);
}

void pil_set_inputs(void *h, uint8_t bits)
{
    pil_t *p = (pil_t *)h;
    p->inputs = bits;
    sync_inputs(p);
    p->version++;
}

int pil_rx_queue(void *h, uint64_t rel, const uint8_t *bytes, uint32_t n)
{
    pil_t *p = (pil_t *)h;
    uint32_t i, cap = p->q_cap;
    if (!grow((void **)&p->q_rel, &cap, p->q_n + n, sizeof(uint64_t))) return -1;
    cap = p->q_cap;
    if (!grow((void **)&p->q_byte, &cap, p->q_n + n, 1u)) return -1;
    p->q_cap = cap;
    for (i = 0; i < n; i++) {
        p->q_rel[p->q_n] = rel;
        p->q_byte[p->q_n] = bytes[i];
        p->q_n++;
    }
    return 0;
}

/* Runs until `end_rel` cycles after the timer started (or `boot_limit` cycles after reset if
 * it never starts). Returns a STOP_* code; resumable after STOP_END. */
int pil_run(void *h, uint64_t end_rel, uint64_t boot_limit)
{
    pil_t *p = (pil_t *)h;
    for (;;) {
        uint64_t end, next;
        deliver(p);
        p->end_rel = end_rel;
        p->boot_limit = boot_limit;
        update_end(p);
        end = p->end_abs;
        if (p->cycles >= end) {
            return p->timer_started ? STOP_END : STOP_BOOT;
        }
        if (p->entries > 2u * p->raises + p->storm_slack) {
            return STOP_STORM;
        }
        if (p->in_isr && p->isr_limit != 0u && p->cycles - p->isr_start_cycle > p->isr_limit) {
            return STOP_HUNG_ISR;
        }
        if (!p->in_isr && p->pending && can_enter(p)) {
            int r = enter(p);
            if (r >= 0) {
                return r;
            }
            continue;
        }
        next = p->next_raise;
        if (p->timer_started && p->q_head < p->q_n && p->timer_start + p->q_rel[p->q_head] < next) {
            next = p->timer_start + p->q_rel[p->q_head];
        }
        if (end < next) {
            next = end;
        }
        if (p->idle && !p->in_isr) {
            p->idle = 0;
            if (next > p->cycles) {
                p->idle_cycles += next - p->cycles;
                p->cycles = next;
            }
            continue;
        }
        p->idle = 0;
        p->next_event = next;
        p->end_abs = end;
        p->intr_fault = 0;
        p->uc_err = (int)uc_emu_start(p->uc, (uint64_t)(p->pc | 1u), EXIT_PC, 0, 0);
        {
            uint32_t pc = 0u;
            uc_reg_read(p->uc, UC_ARM_REG_PC, &pc);
            p->pc = pc;
        }
        if (!p->in_isr) {
            check_outputs(p);
        }
        if (p->intr_fault != 0) {
            p->uc_err = UC_ERR_EXCEPTION;
            return STOP_FAULT;
        }
        /* Returning to EXC_RETURN fetches from the execute-never system region: unicorn stops
         * there with an exception before executing anything, which is where the unstacking
         * starts. */
        if (p->uc_err == UC_ERR_EXCEPTION && p->pc == EXIT_PC && p->in_isr) {
            p->uc_err = UC_ERR_OK;
        }
        if (p->uc_err != UC_ERR_OK) {
            p->fault_pc = p->pc;
            return STOP_FAULT;
        }
        if (p->pc == EXIT_PC) {
            if (!p->in_isr) {
                p->fault_pc = p->pc;
                return STOP_FAULT;
            }
            {
                int r = leave(p);
                if (r >= 0) {
                    return r;
                }
            }
        }
    }
}

/* Counters, in this order (docs: emulator/targets/cortexm3.py STATS). */
void pil_stats(void *h, uint64_t *out)
{
    pil_t *p = (pil_t *)h;
    uint64_t v[] = { p->cycles, p->instructions, p->main_instr, p->isr_instr, p->idle_cycles,
                     p->overhead_cycles, p->timer_started ? p->timer_start : UINT64_MAX,
                     p->raises, p->lost, p->entries, (uint64_t)p->uc_err, p->fault_pc,
                     p->rx_overflows, p->timer_period_reg, (uint64_t)p->in_isr, p->raise_k,
                     p->rx_len + (p->q_n - p->q_head), p->tx_n, p->dbg[2], p->dbg[3] };
    memcpy(out, v, sizeof v);
}

uint32_t pil_take_isr(void *h, uint32_t *instr, uint32_t *cycles, uint32_t max)
{
    pil_t *p = (pil_t *)h;
    uint32_t n = (p->n_isr < max) ? p->n_isr : max;
    memcpy(instr, p->isr_n_instr, (size_t)n * sizeof(uint32_t));
    memcpy(cycles, p->isr_n_cycles, (size_t)n * sizeof(uint32_t));
    memmove(p->isr_n_instr, p->isr_n_instr + n, (size_t)(p->n_isr - n) * sizeof(uint32_t));
    memmove(p->isr_n_cycles, p->isr_n_cycles + n, (size_t)(p->n_isr - n) * sizeof(uint32_t));
    p->n_isr -= n;
    return n;
}

uint32_t pil_take_edges(void *h, int32_t *req, uint64_t *cycle, uint8_t *bits, uint32_t max)
{
    pil_t *p = (pil_t *)h;
    uint32_t n = (p->n_edges < max) ? p->n_edges : max;
    memcpy(req, p->edge_req, (size_t)n * sizeof(int32_t));
    memcpy(cycle, p->edge_cycle, (size_t)n * sizeof(uint64_t));
    memcpy(bits, p->edge_bits, n);
    memmove(p->edge_req, p->edge_req + n, (size_t)(p->n_edges - n) * sizeof(int32_t));
    memmove(p->edge_cycle, p->edge_cycle + n, (size_t)(p->n_edges - n) * sizeof(uint64_t));
    memmove(p->edge_bits, p->edge_bits + n, p->n_edges - n);
    p->n_edges -= n;
    return n;
}

uint32_t pil_take_tx(void *h, uint8_t *buf, uint32_t max)
{
    pil_t *p = (pil_t *)h;
    uint32_t n = (p->tx_n < max) ? p->tx_n : max;
    memcpy(buf, p->tx, n);
    memmove(p->tx, p->tx + n, p->tx_n - n);
    p->tx_n -= n;
    return n;
}

uint8_t *pil_eeprom(void *h)
{
    return ((pil_t *)h)->ee;
}

int pil_eeprom_dirty(void *h)
{
    pil_t *p = (pil_t *)h;
    int d = p->ee_dirty;
    p->ee_dirty = 0;
    return d;
}

uint32_t pil_block_count(const uint8_t *code, uint32_t size)
{
    return cm3_thumb_count(code, size);
}

uint8_t pil_out_bits(void *h)
{
    return out_bits((const pil_t *)h);
}

/* Bytes lost on the wire before the UART: the receiver reports an overrun. */
void pil_rx_drop(void *h, uint32_t n)
{
    pil_t *p = (pil_t *)h;
    if (n != 0u) {
        p->rx_sts |= 0x10u;                   /* UART_RX_STS_OVERRUN */
        p->rx_overflows += n;
        p->version++;
    }
}
