/*
 * cm3_count.c - instruction counting for shapegen build's Cortex-M3 measurement, as a native
 * unicorn block hook (compiled at run time against the binding's libunicorn, driven through
 * ctypes). A Python callback per basic block costs ~0.8 us and a tree executes ~15 M blocks
 * (issue 11: 13.09 s -> 0.85 s per tree).
 *
 * Exactly the rule of cortexm3.Cm3Machine's Python hook, which stays the reference: every
 * block adds its Thumb-2 instructions (32-bit ones start 0b11101/11110/11111), and the calls
 * of one probed function are timed from its entry block to the block at its return address
 * (LR at entry), that block excluded.
 */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <unicorn/unicorn.h>
#include "cm3_thumb.h"

#define CACHE_BYTES (256u * 1024u)     /* flash: block costs cached by address */

typedef struct {
    uc_engine *uc;
    uc_hook hook;
    uint64_t instructions;
    uint64_t probe, probe_ret, probe_start;
    int probe_on, ret_on;
    uint64_t *calls;
    uint32_t n_calls, cap_calls;
    uint16_t *cache_size, *cache_n;
} cnt_t;

void *cnt_new(uc_engine *uc);
void cnt_free(void *h);
uint64_t cnt_instructions(void *h);
void cnt_set_probe(void *h, uint64_t addr, int on);
uint32_t cnt_calls(void *h);
uint32_t cnt_take_calls(void *h, uint64_t *out, uint32_t max);
static void on_block(uc_engine *uc, uint64_t addr, uint32_t size, void *user)
{
    cnt_t *c = (cnt_t *)user;
    uint32_t n;
    if (c->ret_on && addr == c->probe_ret) {
        if (c->n_calls == c->cap_calls) {
            uint32_t cap = c->cap_calls ? 2u * c->cap_calls : 4096u;
            uint64_t *q = (uint64_t *)realloc(c->calls, (size_t)cap * sizeof *q);
            if (q != NULL) {
                c->calls = q;
                c->cap_calls = cap;
            }
        }
        if (c->n_calls < c->cap_calls) {
            c->calls[c->n_calls++] = c->instructions - c->probe_start;
        }
        c->ret_on = 0;
    }
    if (c->probe_on && addr == c->probe) {
        uint32_t lr = 0u;
        c->probe_start = c->instructions;
        uc_reg_read(uc, UC_ARM_REG_LR, &lr);
        c->probe_ret = lr & ~1u;
        c->ret_on = 1;
    }
    if (addr < CACHE_BYTES && c->cache_size[addr >> 1] == size && size != 0u) {
        n = c->cache_n[addr >> 1];
    } else {
        uint8_t buf[8192];
        uint32_t len = (size < sizeof buf) ? size : (uint32_t)sizeof buf;
        n = (uc_mem_read(uc, addr, buf, len) == UC_ERR_OK) ? cm3_thumb_count(buf, len) : 0u;
        if (addr < CACHE_BYTES && size < 0xFFFFu) {
            c->cache_size[addr >> 1] = (uint16_t)size;
            c->cache_n[addr >> 1] = (uint16_t)n;
        }
    }
    c->instructions += n;
}

void *cnt_new(uc_engine *uc)
{
    cnt_t *c = (cnt_t *)calloc(1, sizeof *c);
    if (c == NULL) {
        return NULL;
    }
    c->uc = uc;
    c->cache_size = (uint16_t *)calloc(CACHE_BYTES / 2u, sizeof(uint16_t));
    c->cache_n = (uint16_t *)calloc(CACHE_BYTES / 2u, sizeof(uint16_t));
    if (c->cache_size == NULL || c->cache_n == NULL
        || uc_hook_add(uc, &c->hook, UC_HOOK_BLOCK, (void *)on_block, c, 1, 0) != UC_ERR_OK) {
        cnt_free(c);
        return NULL;
    }
    return c;
}

void cnt_free(void *h)
{
    cnt_t *c = (cnt_t *)h;
    if (c == NULL) {
        return;
    }
    if (c->hook != 0u) {
        uc_hook_del(c->uc, c->hook);
    }
    free(c->calls);
    free(c->cache_size);
    free(c->cache_n);
    free(c);
}

uint64_t cnt_instructions(void *h)
{
    return ((cnt_t *)h)->instructions;
}

void cnt_set_probe(void *h, uint64_t addr, int on)
{
    cnt_t *c = (cnt_t *)h;
    c->probe = addr;
    c->probe_on = on;
}

uint32_t cnt_calls(void *h)
{
    return ((cnt_t *)h)->n_calls;
}

uint32_t cnt_take_calls(void *h, uint64_t *out, uint32_t max)
{
    cnt_t *c = (cnt_t *)h;
    uint32_t n = (c->n_calls < max) ? c->n_calls : max;
    memcpy(out, c->calls, (size_t)n * sizeof *out);
    c->n_calls = 0u;
    return n;
}
