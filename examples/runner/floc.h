/* runner/floc.h - flocs of a run ([output] flocs): per biological step the
   number of flocs and the largest one's size and shape for stats.csv, and
   the split and merge events between steps for flocs.csv.

   A floc is a connected component over contacts and EPS bonds
   (ibm_dem_clusters; without a substratum there are no wall links). The
   largest floc is the one of the most biomass (cells and shells; ties: the
   one whose first agent comes first). Its metrics are ibm_aggregate_measure's,
   with minimum images along the periodic axes. Events come from
   ibm_floc_match on the labels of consecutive steps. All memory is taken at
   setup for the run's capacity; nothing is allocated in a step. Part of
   examples/ibm.c (one translation unit). */
#ifndef RN_FLOC_H
#define RN_FLOC_H

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef struct rn_flocs {
    int on;
    FILE *csv;                    /* flocs.csv */
    size_t capacity;
    ibm_real period[3];           /* periodic lengths for the metrics (0: not periodic) */
    /* now */
    uint32_t *label;              /* capacity: the floc of each agent */
    ibm_real *mass;               /* capacity: mass + eps_mass of each agent */
    double *floc_mass;            /* capacity: biomass per floc */
    size_t *members;              /* capacity: the largest floc's agents */
    ibm_real *scratch;            /* 2 capacity: ibm_aggregate_measure */
    size_t n_flocs;
    ibm_aggregate largest;
    /* the step before, for the events */
    uint64_t *prev_id;
    uint32_t *prev_label;
    ibm_real *prev_mass;
    size_t prev_n, prev_nc;
    int have_prev;
    void *match;                  /* ibm_floc_match scratch */
    size_t match_bytes;
    uint64_t splits, merges;      /* cumulative events */
    /* of the step being written */
    uint64_t step;
    double time;
} rn_flocs;

static void rn_flocs_free(rn_flocs *f)
{
    if (f->csv) fclose(f->csv);
    free(f->label); free(f->mass); free(f->floc_mass); free(f->members); free(f->scratch);
    free(f->prev_id); free(f->prev_label); free(f->prev_mass); free(f->match);
    memset(f, 0, sizeof *f);
}

/* Memory for capacity agents (nothing is written yet). Returns 0 or -1. */
static int rn_flocs_init(rn_flocs *f, size_t capacity, const ibm_real period[3])
{
    memset(f, 0, sizeof *f);
    f->on = 1;
    f->capacity = capacity;
    memcpy(f->period, period, sizeof f->period);
    f->label = (uint32_t *)malloc(capacity * sizeof *f->label);
    f->mass = (ibm_real *)malloc(capacity * sizeof *f->mass);
    f->floc_mass = (double *)malloc(capacity * sizeof *f->floc_mass);
    f->members = (size_t *)malloc(capacity * sizeof *f->members);
    f->scratch = (ibm_real *)malloc(2 * capacity * sizeof *f->scratch);
    f->prev_id = (uint64_t *)malloc(capacity * sizeof *f->prev_id);
    f->prev_label = (uint32_t *)malloc(capacity * sizeof *f->prev_label);
    f->prev_mass = (ibm_real *)malloc(capacity * sizeof *f->prev_mass);
    f->match_bytes = ibm_floc_match_mem_size(capacity, capacity, capacity, capacity);
    f->match = malloc(f->match_bytes);
    if (!f->label || !f->mass || !f->floc_mass || !f->members || !f->scratch || !f->prev_id || !f->prev_label ||
        !f->prev_mass || !f->match) {
        rn_flocs_free(f);
        return -1;
    }
    return 0;
}

/* dir/flocs.csv: a new file with its header, or (append, on resume) the
   existing one, already cut back to its length at the checkpoint. 0 or -1. */
static int rn_flocs_open(rn_flocs *f, const char *dir, int append)
{
    char path[768];
    snprintf(path, sizeof path, "%s/flocs.csv", dir);
    f->csv = fopen(path, append ? "a" : "w");
    if (!f->csv) return -1;
    if (!append) fprintf(f->csv, "time,step,kind,agents,biomass,parts,part_agents,part_biomass\n");
    return fflush(f->csv) == 0 ? 0 : -1;
}

/* One row of flocs.csv: the whole, then the parts as ';'-separated lists. */
static void rn_flocs_event(void *user, const ibm_floc_event *e)
{
    rn_flocs *f = (rn_flocs *)user;
    size_t q;
    fprintf(f->csv, "%.17g,%llu,%s,%zu,%.9g,%zu,", f->time, (unsigned long long)f->step,
            e->kind == IBM_FLOC_SPLIT ? "split" : "merge", e->whole.agents, e->whole.mass, e->n_parts);
    for (q = 0; q < e->n_parts; q++) fprintf(f->csv, "%s%zu", q ? ";" : "", e->parts[q].agents);
    fputc(',', f->csv);
    for (q = 0; q < e->n_parts; q++) fprintf(f->csv, "%s%.9g", q ? ";" : "", e->parts[q].mass);
    fputc('\n', f->csv);
}

/* The flocs after `step` steps at `time`: metrics, events since the last call. */
static ibm_result rn_flocs_update(rn_flocs *f, ibm_dem *dem, ibm_world *w, uint64_t step, double time)
{
    ibm_pool *p = &w->pool;
    size_t i, n, nc = 0, best = 0, nm = 0, splits = 0, merges = 0;
    ibm_result res = ibm_dem_clusters(dem, p, f->label, NULL, &nc);
    if (res != IBM_OK) return res;
    n = p->count;
    f->step = step;
    f->time = time;
    f->n_flocs = nc;
    for (i = 0; i < nc; i++) f->floc_mass[i] = 0;
    for (i = 0; i < n; i++) {
        f->mass[i] = p->mass[i] + p->eps_mass[i];
        f->floc_mass[f->label[i]] += f->mass[i];
    }
    for (i = 1; i < nc; i++) if (f->floc_mass[i] > f->floc_mass[best]) best = i;
    for (i = 0; i < n; i++) if (nc && f->label[i] == best) f->members[nm++] = i;
    ibm_aggregate_measure(p, &w->kin, f->members, nm, f->period, f->scratch, &f->largest);
    if (f->have_prev) {
        ibm_floc_frame before, after;
        before.n = f->prev_n; before.n_components = f->prev_nc; before.id = f->prev_id; before.parent = NULL;
        before.label = f->prev_label; before.mass = f->prev_mass;
        after.n = n; after.n_components = nc; after.id = p->id; after.parent = p->parent;
        after.label = f->label; after.mass = f->mass;
        res = ibm_floc_match(&before, &after, f->match, f->match_bytes, &w->log, rn_flocs_event, f, &splits, &merges);
        if (res != IBM_OK) return res;
        f->splits += splits;
        f->merges += merges;
        if (splits + merges) fflush(f->csv);
    }
    memcpy(f->prev_id, p->id, n * sizeof *f->prev_id);
    memcpy(f->prev_label, f->label, n * sizeof *f->prev_label);
    memcpy(f->prev_mass, f->mass, n * sizeof *f->prev_mass);
    f->prev_n = n;
    f->prev_nc = nc;
    f->have_prev = 1;
    return IBM_OK;
}

/* The state carried from one step to the next (snapshot section FLOC): the
   last step's agents, labels and masses for the events of the next, and
   the cumulative counts. The metrics are recomputed at every step before
   they are written, so they need not be saved. */
static ibm_result rn_flocs_snapshot(void *object, ibm_snapshot *s)
{
    rn_flocs *f = (rn_flocs *)object;
    uint64_t u[5];     /* have_prev, prev_n, prev_nc, splits, merges */
    u[0] = (uint64_t)f->have_prev; u[1] = f->prev_n; u[2] = f->prev_nc; u[3] = f->splits; u[4] = f->merges;
    ibm_snap_begin_section(s, "FLOC", 1);
    if (ibm_snap_writing(s)) ibm_snap_put(s, u, sizeof u);
    else {
        ibm_snap_get(s, u, sizeof u);
        if (s->err != IBM_OK) return s->err;
        if (u[1] > f->capacity || u[2] > u[1] || u[0] > 1) {
            char msg[160];
            snprintf(msg, sizeof msg, "flocs: the last step's %llu agents in %llu flocs (flag %llu) are not a state of "
                     "a run of capacity %zu", (unsigned long long)u[1], (unsigned long long)u[2],
                     (unsigned long long)u[0], f->capacity);
            ibm_snap_error(s, IBM_ERR_FORMAT, msg);
            return s->err;
        }
    }
    ibm_snap_array(s, f->prev_id, (size_t)u[1] * sizeof *f->prev_id);
    if (!ibm_snap_writing(s) && s->err == IBM_OK && (size_t)u[1] * sizeof(uint32_t) <= s->cap - s->pos) {
        /* every label names one of the flocs (checked before anything is loaded) */
        size_t i;
        for (i = 0; i < (size_t)u[1]; i++) {
            uint32_t l;
            memcpy(&l, s->buf + s->pos + i * sizeof l, sizeof l);
            if (l >= u[2]) { ibm_snap_error(s, IBM_ERR_FORMAT, "flocs: a label beyond the number of flocs"); return s->err; }
        }
    }
    ibm_snap_array(s, f->prev_label, (size_t)u[1] * sizeof *f->prev_label);
    ibm_snap_array(s, f->prev_mass, (size_t)u[1] * sizeof *f->prev_mass);
    if (s->mode == IBM_SNAP_LOAD && s->err == IBM_OK) {
        f->have_prev = (int)u[0]; f->prev_n = (size_t)u[1]; f->prev_nc = (size_t)u[2];
        f->splits = u[3]; f->merges = u[4];
    }
    ibm_snap_end_section(s);
    return s->err;
}

static void rn_flocs_header(const rn_flocs *f, FILE *out)
{
    if (!f->on) return;
    fprintf(out, ",flocs,floc_agents,floc_biomass,floc_eq_diameter,floc_radius_gyration,floc_fractal_dimension"
                 ",floc_fit_rmin,floc_fit_rmax,floc_splits,floc_merges");
}

static void rn_flocs_row(const rn_flocs *f, FILE *out)
{
    const ibm_aggregate *a = &f->largest;
    if (!f->on) return;
    fprintf(out, ",%zu,%zu,%.17g,%.9g,%.9g,%.6g,%.9g,%.9g,%llu,%llu", f->n_flocs, a->agents, a->mass, a->eq_diameter,
            a->radius_gyration, a->fractal_dimension, a->fit_rmin, a->fit_rmax, (unsigned long long)f->splits,
            (unsigned long long)f->merges);
}

#endif /* RN_FLOC_H */
