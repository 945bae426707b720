/*
 * shaper_schedule.c - hoist-length scheduling of the toggle core. Semantics: see
 * shaper_schedule.h. C99, <stdint.h>/<stdbool.h> and the core only.
 */
#include "shaper_schedule.h"

static void sg_schedule_image(sg_schedule_image_t *img, const sg_table_t *t, uint8_t index)
{
    img->ticks = t->toggle_ticks;
    img->ticks_end = t->toggle_ticks + t->count;
    img->min_safe_hold_ticks = t->min_safe_hold_ticks;
    img->first_gap_ticks = (t->count > 1u) ? t->toggle_ticks[1] : (uint32_t)INT32_MAX;
    img->table = t;
    img->index = index;
}

/* Shape of the configuration, then every table verified (the tick never recomputes a CRC). */
static bool sg_schedule_config_ok(const sg_schedule_config_t *cfg)
{
    uint8_t i;
    bool ok = (cfg != 0) && (cfg->segments >= 1u) && (cfg->segments < SG_SCHEDULE_MAX_TABLES)
              && (cfg->tables != 0) && (cfg->bounds_mm != 0);
    for (i = 0u; ok && (i <= cfg->segments); i++) {
        ok = sg_table_verify(cfg->tables[i]);
    }
    for (i = 1u; ok && (i <= cfg->segments); i++) {
        ok = cfg->bounds_mm[i] > cfg->bounds_mm[i - 1u];
    }
    return ok;
}

static void sg_schedule_fill(sg_schedule_image_t *images, const sg_schedule_config_t *cfg)
{
    uint8_t i;
    for (i = 0u; i <= cfg->segments; i++) {
        sg_schedule_image(&images[i], cfg->tables[i], i);
    }
}

/* The four words sg_core_set_table() would copy (precomputed): O(1). */
static void sg_schedule_install(sg_schedule_t *s, sg_core_t *c, const sg_schedule_image_t *img)
{
    s->active = img;
    c->ticks = img->ticks;
    c->ticks_end = img->ticks_end;
    c->min_safe_hold_ticks = img->min_safe_hold_ticks;
    c->first_gap_ticks = img->first_gap_ticks;
    c->table = img->table;
}

bool sg_schedule_init(sg_schedule_t *s, sg_core_t *c, const sg_schedule_config_t *cfg,
                      uint32_t dead_time_ticks)
{
    const bool ok = sg_schedule_config_ok(cfg);
    s->cfg = cfg;
    s->staged_cfg = 0;
    s->bank = 0u;
    s->stage = SG_STAGE_NONE;
    s->suspended = false;
    s->max_age_ticks = ok ? cfg->max_age_ticks : 0u;
    s->hoist_mm = 0u;
    s->hoist_valid = false;
    if (ok) {
        sg_schedule_fill(s->images[0], cfg);
        sg_core_init(c, cfg->tables[0], dead_time_ticks);
    }
    s->wanted = &s->images[0][0];
    s->active = &s->images[0][0];
    s->reading_tick = c->now - s->max_age_ticks - 1u;   /* no reading yet: stale */
    return ok;
}

uint8_t sg_schedule_segment_of(const sg_schedule_t *s, uint32_t hoist_mm, bool valid)
{
    const uint32_t *b = s->cfg->bounds_mm;
    const uint8_t n = s->cfg->segments;
    uint8_t i;
    if (!valid || (hoist_mm < b[0]) || (hoist_mm > b[n])) {
        return 0u;
    }
    for (i = 1u; i < n; i++) {
        if (hoist_mm < b[i]) {
            return i;
        }
    }
    return n;
}

void sg_schedule_update(sg_schedule_t *s, uint32_t now, uint32_t hoist_mm, bool valid)
{
    s->wanted = &s->images[s->bank][sg_schedule_segment_of(s, hoist_mm, valid)];
    s->reading_tick = now;
    s->hoist_mm = hoist_mm;
    s->hoist_valid = valid;
}

bool sg_schedule_stage(sg_schedule_t *s, const sg_schedule_config_t *cfg)
{
    if (!sg_schedule_config_ok(cfg)) {
        return false;
    }
    sg_schedule_fill(s->images[s->bank ^ 1u], cfg);
    s->staged_cfg = cfg;
    s->stage = SG_STAGE_PENDING;
    return true;
}

uint8_t sg_schedule_stage_state(sg_schedule_t *s)
{
    const uint8_t st = s->stage;
    if ((st == SG_STAGE_ADOPTED) || (st == SG_STAGE_REFUSED)) {
        s->stage = SG_STAGE_NONE;
    }
    return st;
}

uint8_t sg_schedule_poll(sg_schedule_t *s, sg_core_t *c)
{
    const sg_schedule_image_t *img;
    if (s->stage == SG_STAGE_PENDING) {
        if (!sg_core_idle(c)) {
            s->stage = SG_STAGE_REFUSED;          /* never switch under a running maneuver */
        } else {
            /* The flip and the install are one masked step: the next press runs the new
             * schedule's table, and nothing references the old configuration any more. */
            s->bank ^= 1u;
            s->cfg = s->staged_cfg;
            s->staged_cfg = 0;
            s->max_age_ticks = s->cfg->max_age_ticks;
            s->suspended = false;
            s->wanted = &s->images[s->bank][sg_schedule_segment_of(s, s->hoist_mm, s->hoist_valid)];
            img = ((uint32_t)(c->now - s->reading_tick) > s->max_age_ticks)
                  ? &s->images[s->bank][0] : s->wanted;
            sg_schedule_install(s, c, img);
            s->stage = SG_STAGE_ADOPTED;
        }
    }
    if (s->suspended || (c->table != s->active->table)) {
        s->suspended = true;            /* the bench link committed its own table */
        return SG_SCHEDULE_SUSPENDED;
    }
    img = s->wanted;
    if ((uint32_t)(c->now - s->reading_tick) > s->max_age_ticks) {
        img = &s->images[s->bank][0];
    }
    if ((img != s->active) && sg_core_idle(c)) {
        sg_schedule_install(s, c, img);
    }
    return s->active->index;
}

uint8_t sg_schedule_selected(const sg_schedule_t *s)
{
    return s->suspended ? SG_SCHEDULE_SUSPENDED : s->active->index;
}

const sg_schedule_config_t *sg_schedule_config(const sg_schedule_t *s)
{
    return s->cfg;
}

uint32_t sg_schedule_hoist_mm(const sg_schedule_t *s)
{
    return s->hoist_mm;
}

bool sg_schedule_hoist_valid(const sg_schedule_t *s)
{
    return s->hoist_valid;
}

bool sg_schedule_hoist_fresh(const sg_schedule_t *s, uint32_t now)
{
    return (uint32_t)(now - s->reading_tick) <= s->max_age_ticks;
}

uint32_t sg_schedule_sizeof(void)
{
    return (uint32_t)sizeof(sg_schedule_t);
}
