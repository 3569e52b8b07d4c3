/* ibm - the scene runner: the program a new user runs first.

       build/ibm run scenes/default.ini --out out/default
       build/ibm check scenes/fig4_delta_low_kappa_low.ini
       build/ibm render out/default
       build/ibm --help

   It embeds the three headers exactly as any user would: this one file
   defines IBM_IMPLEMENTATION, and the runner uses only their public API. The
   runner's own parts (scene files, writers, renderer, the run) are in
   examples/runner/. Exit codes: 0 success, 1 a run that failed, 2 bad input. */
#define _POSIX_C_SOURCE 200809L
#define IBM_IMPLEMENTATION
#include "ibm.h"
#include "ibm_grid.h"
#include "ibm_dem.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>
#include <sys/types.h>
#include <sys/wait.h>
#include <dirent.h>

#include "runner/ini.h"
#include "runner/png.h"
#include "runner/vtk.h"
#include "runner/render.h"
#include "runner/scene.h"

#define RN_EXIT_OK 0
#define RN_EXIT_FAILED 1
#define RN_EXIT_INPUT 2
#define RN_STR_(x) #x
#define RN_STR(x) RN_STR_(x)

static void usage(FILE *f)
{
    fprintf(f,
        "ibm %s - individual-based biofilm scenes (Jayathilake et al., PLOS ONE 2017)\n"
        "\n"
        "usage:\n"
        "  ibm run SCENE.ini [--out DIR] [--set section.key=value ...] [--seed N]\n"
        "                    [--replicates N] [--jobs N] [--checkpoint-every K] [--from SRC] [--quiet]\n"
        "                          run a scene; outputs in DIR (default out/SCENE)\n"
        "  ibm resume DIR [--checkpoint-every K] [--quiet]\n"
        "                          continue a run from DIR/checkpoint.bin (its scene is\n"
        "                          DIR/scene.resolved.ini); the outputs are cut back to the\n"
        "                          checkpoint and appended to, as if the run had never stopped\n"
        "  ibm check SCENE.ini [--set section.key=value ...] [--seed N]\n"
        "                          validate the scene and print it resolved; runs nothing\n"
        "  ibm render DIR [--width N]\n"
        "                          PNG images (side and top views) from a run's .vtp files\n"
        "  ibm keys                every scene key with default and range (Markdown, docs/scenes.md)\n"
        "  ibm --help              this text\n"
        "  ibm --version           the version\n"
        "\n"
        "options of run and check:\n"
        "  --out DIR               output directory (run); created if missing; an earlier run's\n"
        "                          output there is replaced (its frames are removed first,\n"
        "                          other files stay)\n"
        "  --set section.key=value override one key of the scene (repeatable)\n"
        "  --seed N                the random seed (same as --set run.seed=N)\n"
        "  --replicates N          N runs with seeds seed .. seed+N-1 into DIR/rep-1 .. DIR/rep-N,\n"
        "                          and DIR/summary.csv with the mean and standard deviation of\n"
        "                          the final metrics\n"
        "  --jobs N                replicates run in N processes at once (default 1)\n"
        "  --checkpoint-every K    write DIR/checkpoint.bin at step 0, every K biological steps\n"
        "                          and at the end, atomically (a run killed at any moment can be\n"
        "                          resumed); with --replicates, one per DIR/rep-K\n"
        "  --from SRC              (run) start from SRC/checkpoint.bin, the state of another run,\n"
        "                          instead of the inoculum: the scene must equal SRC/scene.resolved.ini\n"
        "                          but in [flow], [output] and the [run] stop keys (stop_time,\n"
        "                          stop_volume_fraction, max_steps, stop_height), e.g. one grown\n"
        "                          biofilm sheared at several rates\n"
        "  --quiet                 no progress and no notes on stderr (errors still)\n"
        "\n"
        "outputs in DIR: stats.csv (one row per biological step), run.pvd with agents_*.vtp and\n"
        "fields_*.vti (ParaView), agents.lammpstrj (OVITO), detachment.csv, flocs.csv (split and\n"
        "merge events, with [output] flocs), png/side_*.png and png/top_*.png, scene.resolved.ini\n"
        "(every key and the value used).\n"
        "\n"
        "exit codes: 0 success, 1 a run that failed, 2 bad input (nothing is written then).\n"
        "scene keys: docs/scenes.md, or `ibm keys`; every error message: docs/errors.md.\n", IBM_VERSION_STRING);
}

static int bad_usage(const char *fmt, const char *arg)
{
    fprintf(stderr, "ibm: error: ");
    fprintf(stderr, fmt, arg);
    fprintf(stderr, "\n(see %s --help)\n", rn_prog);
    return RN_EXIT_INPUT;
}

static int parse_count(const char *s, long long lo, long long hi, long long *out)
{
    char *end;
    long long v;
    errno = 0;
    v = strtoll(s, &end, 10);
    if (!*s || *end || errno == ERANGE || v < lo || v > hi) return -1;
    *out = v;
    return 0;
}

typedef struct cli {
    const char *cmd, *scene, *out, *from;
    const char *sets[256];
    int set_argi[256];
    int nsets;
    const char *seed;
    int seed_argi;
    long long replicates, jobs, width, ckpt_every;
    int replicates_given;         /* --replicates on the command line: DIR/rep-K even for N = 1 */
    unsigned given;               /* the options given, as bits of rn_opt_names */
    int help;                     /* --help after the command */
    int quiet;
    int restricted;               /* resume: only --checkpoint-every and --quiet */
    const char *forbidden;        /* the first option resume does not take */
} cli;

/* The options: those that take a value, then --quiet; a bit each in cli.given. */
enum { OPT_SET, OPT_OUT, OPT_SEED, OPT_REPLICATES, OPT_JOBS, OPT_WIDTH, OPT_CKPT, OPT_FROM, OPT_QUIET, RN_NOPTS };
static const char *const rn_opt_names[RN_NOPTS] = { "--set", "--out", "--seed", "--replicates", "--jobs", "--width",
                                                    "--checkpoint-every", "--from", "--quiet" };
#define OPT(k) (1u << (k))
/* Paths (scene, --out, --from, DIR) longer than this are refused rather than
   cut: the runner's path buffers add file names of up to 40 characters. */
#define RN_PATH_LIMIT 400

static int opt_bit(const char *a)
{
    int k;
    for (k = 0; k < RN_NOPTS; k++) if (!strcmp(a, rn_opt_names[k])) return k;
    return -1;
}

/* Whether the command takes each option it was given; 0 or the exit code. */
static int check_options(const cli *c)
{
    static const struct { const char *cmd; unsigned ok; const char *why; } table[] = {
        { "run", ~OPT(OPT_WIDTH), " (--width is render's; a run's renders take [output] png_width)" },
        /* (check's --from and resume's options have their own messages, in cmd_check and cmd_resume) */
        { "check", OPT(OPT_SET) | OPT(OPT_SEED) | OPT(OPT_FROM) | OPT(OPT_QUIET), " (check validates the scene and writes nothing)" },
        { "render", OPT(OPT_WIDTH) | OPT(OPT_QUIET), " (render reads DIR's .vtp files)" },
    };
    size_t t;
    int k;
    for (t = 0; t < sizeof table / sizeof table[0]; t++) {
        if (strcmp(c->cmd, table[t].cmd)) continue;
        for (k = 0; k < RN_NOPTS; k++) {
            if ((c->given & OPT(k)) && !(table[t].ok & OPT(k))) {
                fprintf(stderr, "ibm: error: %s does not take %s%s\n(see %s --help)\n", c->cmd, rn_opt_names[k], table[t].why, rn_prog);
                return RN_EXIT_INPUT;
            }
        }
    }
    if ((c->given & OPT(OPT_JOBS)) && !c->replicates_given) return bad_usage("--jobs runs replicates at once: it needs --replicates N%s", "");
    return 0;
}

static int parse_cli(int argc, char **argv, cli *c)
{
    int i;
    memset(c, 0, sizeof *c);
    c->replicates = 1;
    c->jobs = 1;
    c->width = 0;
    c->cmd = argv[1];
    for (i = 2; i < argc; i++) {
        const char *a = argv[i];
        const char *val = NULL;
        const int ob = opt_bit(a);
        if (!strcmp(a, "-q") || ob == OPT_QUIET) { c->quiet = 1; c->given |= OPT(OPT_QUIET); continue; }
        if (!strcmp(a, "--help") || !strcmp(a, "-h")) { c->help = 1; continue; }
        if (ob >= 0) {
            if (i + 1 >= argc) return bad_usage("%s needs a value", a);
            val = argv[++i];
        } else if (!strncmp(a, "--", 2)) {
            const char *eq = strchr(a, '=');
            int k;
            /* --option=value */
            for (k = 0; eq && k < OPT_QUIET; k++)
                if ((size_t)(eq - a) == strlen(rn_opt_names[k]) && !strncmp(a, rn_opt_names[k], strlen(rn_opt_names[k]))) {
                    val = eq + 1;
                    a = rn_opt_names[k];
                    break;
                }
            if (!val) return bad_usage("unknown option %s", a);
        }
        if (val) {
            c->given |= OPT(opt_bit(a));
            if (strcmp(a, "--checkpoint-every") && !c->forbidden) c->forbidden = a;
            if (!strcmp(a, "--checkpoint-every")) {
                if (parse_count(val, 1, 100000000, &c->ckpt_every) < 0)
                    return bad_usage("--checkpoint-every %s: allowed: integer in [1, 100000000] (biological steps)", val);
            } else if (!strcmp(a, "--set")) {
                if (c->nsets >= 256) return bad_usage("too many --set options (%s)", val);
                if (strlen(val) > 500) return bad_usage("--set %.60s...: longer than 500 characters", val);
                c->set_argi[c->nsets] = i;
                c->sets[c->nsets++] = val;
            } else if (!strcmp(a, "--out")) {
                if (!*val) return bad_usage("--out needs a directory%s", "");
                if (strlen(val) > RN_PATH_LIMIT) return bad_usage("--out %.60s...: the path is longer than " RN_STR(RN_PATH_LIMIT) " characters", val);
                c->out = val;
            } else if (!strcmp(a, "--from")) {
                if (!*val) return bad_usage("--from needs the output directory of a run%s", "");
                if (strlen(val) > RN_PATH_LIMIT) return bad_usage("--from %.60s...: the path is longer than " RN_STR(RN_PATH_LIMIT) " characters", val);
                c->from = val;
            } else if (!strcmp(a, "--seed")) {
                long long v;
                if (parse_count(val, 0, 4294967295LL, &v) < 0) return bad_usage("--seed %s: allowed: integer in [0, 4294967295]", val);
                c->seed = val;
                c->seed_argi = i;
            } else if (!strcmp(a, "--replicates")) {
                if (parse_count(val, 1, 1000, &c->replicates) < 0) return bad_usage("--replicates %s: allowed: integer in [1, 1000]", val);
                c->replicates_given = 1;
            } else if (!strcmp(a, "--jobs")) {
                if (parse_count(val, 1, 256, &c->jobs) < 0) return bad_usage("--jobs %s: allowed: integer in [1, 256]", val);
            } else {
                if (parse_count(val, 64, 8192, &c->width) < 0) return bad_usage("--width %s: allowed: integer in [64, 8192]", val);
            }
            continue;
        }
        if (c->scene) return bad_usage("unexpected argument %s (one scene or directory per command)", a);
        if (strlen(a) > RN_PATH_LIMIT) return bad_usage("%.60s...: the path is longer than " RN_STR(RN_PATH_LIMIT) " characters", a);
        c->scene = a;
    }
    return 0;
}

/* The scene of the command line: file, then --set in order, then --seed. */
static int load_scene(const cli *c, rn_scene *s, rn_origin *o)
{
    int k;
    rn_scene_defaults(s, o);
    if (rn_parse_file(c->scene, s, o) < 0) return -1;
    for (k = 0; k < c->nsets; k++)
        if (rn_parse_set(c->sets[k], c->set_argi[k], s, o) < 0) return -1;
    if (c->seed) {
        char buf[64];
        snprintf(buf, sizeof buf, "run.seed=%s", c->seed);
        if (rn_parse_set(buf, c->seed_argi, s, o) < 0) return -1;
        o->src[rn_find_key("run", "seed")] = "--seed";
    }
    if (rn_scene_validate(s, o, c->scene) < 0) return -1;
    return rn_scene_check_mechanics(s, o);
}

static void default_out(const char *scene, char *buf, size_t n)
{
    const char *b = strrchr(scene, '/');
    size_t len;
    b = b ? b + 1 : scene;
    len = strlen(b);
    if (len > 4 && !strcmp(b + len - 4, ".ini")) len -= 4;
    snprintf(buf, n, "out/%.*s", (int)len, b);
}

/* ---- check ------------------------------------------------------------- */

static int cmd_check(const cli *c)
{
    rn_scene s;
    rn_origin o;
    double h, delta, kappa, beta;
    if (!c->scene) return bad_usage("check needs a scene file%s", "");
    if (c->from) return bad_usage("--from is an option of run, not of check (%s)", c->from);
    if (load_scene(c, &s, &o) < 0) return RN_EXIT_INPUT;
    {
        /* what the modules check when the run builds them (check refuses what run would) */
        const int rc = rn_try_build(&s, &o);
        if (rc) return rc;
    }
    printf("# %s: valid. The resolved scene (every key, the value used, where it came from):\n\n", c->scene);
    rn_scene_write(stdout, &s, &o);
    h = s.lx / (double)s.nx;
    printf("\n# derived: voxel side %g m", h);
    if (s.kinetics == RN_KIN_TABLE1) {
        /* Eq. 7 of the paper */
        delta = sqrt(s.bulk[0] * s.diff[0] * s.yield / (s.mu_max * s.density * s.lz * s.lz));
        kappa = s.bulk[0] > 0 ? s.ks / s.bulk[0] : 0;
        beta = s.mu_max > 0 ? s.decay / s.mu_max : 0;
        printf("; delta = %.3g, kappa = %.3g, beta = %.3g (Eq. 7)", delta, kappa, beta);
    }
    printf("\n");
    return RN_EXIT_OK;
}

/* ---- run and replicates ------------------------------------------------ */

/* Last data row of a CSV into names/values (numeric columns). */
typedef struct csv_row { int n; char name[160][48]; double v[160]; } csv_row;

static int read_last_row(const char *path, csv_row *row)
{
    size_t len;
    char *doc = rn_slurp(path, &len), *line, *last = NULL, *p;
    int k = 0;
    if (!doc) return -1;
    line = strchr(doc, '\n');
    if (!line) { free(doc); return -1; }
    *line = '\0';
    for (p = line + 1; *p; ) {
        char *e = strchr(p, '\n');
        if (e) *e = '\0';
        if (*p) last = p;
        if (!e) break;
        p = e + 1;
    }
    if (!last) { free(doc); return -1; }
    row->n = 0;
    {
        char *h = doc, *v = last;
        while (h && v && k < 160) {
            char *hc = strchr(h, ','), *vc = strchr(v, ',');
            if (hc) *hc = '\0';
            if (vc) *vc = '\0';
            snprintf(row->name[k], sizeof row->name[k], "%s", h);
            row->v[k] = strtod(v, NULL);
            k++;
            h = hc ? hc + 1 : NULL;
            v = vc ? vc + 1 : NULL;
        }
    }
    row->n = k;
    free(doc);
    return 0;
}

static int write_summary(const char *dir, long long n, const int *ok)
{
    char path[768];
    csv_row *rows = (csv_row *)calloc((size_t)n, sizeof *rows);
    FILE *f;
    long long k, used = 0;
    int j;
    if (!rows) return -1;
    for (k = 0; k < n; k++) {
        if (!ok[k]) continue;
        snprintf(path, sizeof path, "%s/rep-%lld/stats.csv", dir, k + 1);
        if (read_last_row(path, &rows[used]) == 0) used++;
    }
    snprintf(path, sizeof path, "%s/summary.csv", dir);
    f = fopen(path, "w");
    if (!f) { free(rows); return -1; }
    fprintf(f, "metric,mean,sd,n\n");
    if (used > 0) {
        for (j = 0; j < rows[0].n; j++) {
            double m = 0, v = 0;
            long long q;
            if (!strncmp(rows[0].name[j], "wall_", 5)) continue;
            for (q = 0; q < used; q++) m += rows[q].v[j];
            m /= (double)used;
            for (q = 0; q < used; q++) v += (rows[q].v[j] - m) * (rows[q].v[j] - m);
            v = used > 1 ? sqrt(v / (double)(used - 1)) : 0;   /* sample standard deviation */
            fprintf(f, "%s,%.9g,%.9g,%lld\n", rows[0].name[j], m, v, used);
        }
    }
    fclose(f);
    free(rows);
    return 0;
}

static int cmd_run(const cli *c)
{
    rn_scene s;
    rn_origin o;
    char dir[512];
    long long k, running = 0, next = 0, failed = 0;
    int *ok;
    pid_t *pids;
    if (!c->scene) return bad_usage("run needs a scene file%s", "");
    if (c->from && c->replicates > 1)
        return bad_usage("--from %s continues one run: not with --replicates (every replicate would continue the same state)", c->from);
    if (load_scene(c, &s, &o) < 0) return RN_EXIT_INPUT;
    if (c->replicates_given && (double)s.seed + (double)(c->replicates - 1) > 4294967295.0) {
        fprintf(stderr, "ibm: error: --replicates %lld from seed %lld: the last replicate's seed, %.0f, is above the limit 4294967295 "
                "of [run] seed; start from seed %.0f at most\n", c->replicates, (long long)s.seed,
                (double)s.seed + (double)(c->replicates - 1), 4294967295.0 - (double)(c->replicates - 1));
        return RN_EXIT_INPUT;
    }
    if (c->out) snprintf(dir, sizeof dir, "%s", c->out);
    else default_out(c->scene, dir, sizeof dir);
    if (!c->replicates_given) {
        int rc = rn_run_scene(&s, &o, dir, c->quiet, "ibm: ", (uint64_t)c->ckpt_every, c->from);
        if (rc == 0 && !c->quiet) {
            /* the files this run wrote, and the commands that open or repeat them */
            printf("ibm: output in %s/\n"
                   "  stats.csv            one row per biological step (time, agents, height, roughness, ...)\n"
                   "  detachment.csv       one row per detachment event\n", dir);
            if (s.png) printf("  png/side_*.png, png/top_*.png   renders (`%s render %s` redraws them)\n", rn_prog, dir);
            if (s.vtk) printf("  run.pvd              open in ParaView (agents_*.vtp: points, fields_*.vti: voxels)\n");
            if (s.dump) printf("  agents.lammpstrj     open in OVITO\n");
            if (rn_flocs_wanted(&s)) printf("  flocs.csv            the flocs' split and merge events\n");
            printf("  scene.resolved.ini   the scene as run: `%s run %s/scene.resolved.ini%s%s` repeats it\n",
                   rn_prog, dir, c->from ? " --from " : "", c->from ? c->from : "");
        }
        return rc;
    }
    {
        /* the replicates' scene as each will build it, before DIR is made */
        const int rc = rn_try_build(&s, &o);
        if (rc) return rc;
    }
    if (rn_mkdirs(dir) < 0 || access(dir, W_OK) != 0) {
        fprintf(stderr, "ibm: error: cannot create or write the output directory %s: %s\n", dir, strerror(errno));
        return RN_EXIT_INPUT;
    }
    ok = (int *)calloc((size_t)c->replicates, sizeof *ok);
    pids = (pid_t *)calloc((size_t)c->replicates, sizeof *pids);
    if (!ok || !pids) { free(ok); free(pids); return RN_EXIT_FAILED; }
    fflush(stdout);
    fflush(stderr);
    while (next < c->replicates || running > 0) {
        if (next < c->replicates && running < c->jobs) {
            pid_t pid = fork();
            if (pid < 0) { fprintf(stderr, "ibm: error: fork: %s\n", strerror(errno)); failed++; next++; continue; }
            if (pid == 0) {
                rn_scene rs = s;
                rn_origin ro = o;
                char rdir[600], tag[32];
                int rc;
                rs.seed = s.seed + next;
                ro.src[rn_find_key("run", "seed")] = "--replicates (seed + K - 1)";
                ro.line[rn_find_key("run", "seed")] = (int)(next + 1);
                snprintf(rdir, sizeof rdir, "%s/rep-%lld", dir, next + 1);
                snprintf(tag, sizeof tag, "ibm: rep-%lld: ", next + 1);
                rc = rn_run_scene(&rs, &ro, rdir, c->quiet, tag, (uint64_t)c->ckpt_every, NULL);
                fflush(NULL);
                _exit(rc);
            }
            pids[next++] = pid;
            running++;
            continue;
        }
        {
            int status;
            pid_t pid = wait(&status);
            if (pid < 0) break;
            running--;
            for (k = 0; k < c->replicates; k++) {
                if (pids[k] == pid) {
                    ok[k] = WIFEXITED(status) && WEXITSTATUS(status) == 0;
                    if (!ok[k]) failed++;
                }
            }
        }
    }
    if (write_summary(dir, c->replicates, ok) < 0) failed++;
    if (!c->quiet)
        printf("ibm: %lld replicates in %s/rep-1 .. rep-%lld (%lld failed); mean and standard deviation of the final "
               "metrics in %s/summary.csv\n", c->replicates, dir, c->replicates, failed, dir);
    free(ok);
    free(pids);
    return failed ? RN_EXIT_FAILED : RN_EXIT_OK;
}

/* ---- resume ------------------------------------------------------------ */

static int cmd_resume(const cli *c)
{
    int rc;
    if (!c->scene) return bad_usage("resume needs the output directory of a run%s", "");
    if (c->forbidden)
        return bad_usage("resume takes only --checkpoint-every and --quiet, not %s (the scene is DIR/scene.resolved.ini)", c->forbidden);
    rc = rn_resume_scene(c->scene, c->quiet, (uint64_t)c->ckpt_every);
    if (rc == 0 && !c->quiet) printf("ibm: output in %s/\n", c->scene);
    return rc;
}

/* ---- render ------------------------------------------------------------ */

static int cmd_render(const cli *c)
{
    rn_scene s;
    rn_origin o;
    char path[768], *doc, *p;
    size_t len;
    int frames = 0, width, rc = RN_EXIT_OK;
    rn_render_buf rb;
    memset(&rb, 0, sizeof rb);
    if (!c->scene) return bad_usage("render needs the output directory of a run%s", "");
    snprintf(path, sizeof path, "%s/scene.resolved.ini", c->scene);
    rn_scene_defaults(&s, &o);
    if (rn_parse_file(path, &s, &o) < 0 || rn_scene_validate(&s, &o, path) < 0) {
        fprintf(stderr, "ibm: error: %s is not the output directory of a run (no valid scene.resolved.ini)\n", c->scene);
        return RN_EXIT_INPUT;
    }
    width = c->width ? (int)c->width : (int)s.png_width;
    snprintf(path, sizeof path, "%s/run.pvd", c->scene);
    doc = rn_slurp(path, &len);
    if (!doc) {
        fprintf(stderr, "ibm: error: %s: cannot read (the run wrote no VTK files? [output] vtk = false)\n", path);
        return RN_EXIT_INPUT;
    }
    snprintf(path, sizeof path, "%s/png", c->scene);
    if (rn_mkdirs(path) < 0) { free(doc); fprintf(stderr, "ibm: error: cannot create %s\n", path); return RN_EXIT_FAILED; }
    for (p = doc; (p = strstr(p, "<DataSet ")) != NULL; p++) {
        char *ts = strstr(p, "timestep=\""), *fl = strstr(p, "file=\""), *q, name[128], label[96], side[768], top[768];
        unsigned long long step;
        rn_loaded l;
        rn_agents a;
        double t;
        if (!ts || !fl) break;
        t = strtod(ts + 10, NULL);
        q = strchr(fl + 6, '"');
        if (!q || (size_t)(q - (fl + 6)) >= sizeof name) break;
        memcpy(name, fl + 6, (size_t)(q - (fl + 6)));
        name[q - (fl + 6)] = '\0';
        if (strncmp(name, "agents_", 7) != 0) continue;
        step = strtoull(name + 7, NULL, 10);
        snprintf(path, sizeof path, "%s/%s", c->scene, name);
        {
            char why[160];
            const int rv = rn_read_vtp(path, &l, why, sizeof why);
            if (rv == -1) { fprintf(stderr, "ibm: error: %s does not parse as an agents .vtp file\n", path); rc = RN_EXIT_INPUT; break; }
            if (rv < 0) { fprintf(stderr, "ibm: error: %s: %s\n", path, why); rc = RN_EXIT_INPUT; break; }
        }
        a.n = l.n; a.x = l.x; a.y = l.y; a.z = l.z; a.r = l.r; a.g = l.g;
        snprintf(label, sizeof label, "t = %.2f d   N = %zu", t / 86400.0, l.n);
        snprintf(side, sizeof side, "%s/png/side_%06llu.png", c->scene, step);
        snprintf(top, sizeof top, "%s/png/top_%06llu.png", c->scene, step);
        if (rn_render(&rb, &a, RN_VIEW_SIDE | (s.substratum ? 0 : RN_VIEW_FREE), s.lx, s.ly, s.lz, width, label, side) < 0 ||
            rn_render(&rb, &a, RN_VIEW_TOP | (s.substratum ? 0 : RN_VIEW_FREE), s.lx, s.ly, s.lz, width, label, top) < 0) {
            fprintf(stderr, "ibm: error: cannot write %s\n", side);
            rn_loaded_free(&l);
            rc = RN_EXIT_FAILED;
            break;
        }
        rn_loaded_free(&l);
        frames++;
    }
    free(doc);
    rn_render_buf_free(&rb);
    if (rc != RN_EXIT_OK) return rc;
    if (!c->quiet) printf("ibm: %d frames rendered into %s/png/ (side_*.png, top_*.png)\n", frames, c->scene);
    return RN_EXIT_OK;
}

int main(int argc, char **argv)
{
    cli c;
    int rc;
    rn_prog = argv[0] && argv[0][0] ? argv[0] : "ibm";   /* as the user invoked it, for the commands the messages suggest */
    if (argc < 2) { usage(stderr); return RN_EXIT_INPUT; }
    if (!strcmp(argv[1], "--help") || !strcmp(argv[1], "-h") || !strcmp(argv[1], "help")) { usage(stdout); return RN_EXIT_OK; }
    if (!strcmp(argv[1], "--version")) { printf("ibm %s\n", IBM_VERSION_STRING); return RN_EXIT_OK; }
    if (!strcmp(argv[1], "keys")) { rn_keys_markdown(stdout); return RN_EXIT_OK; }
    rc = parse_cli(argc, argv, &c);
    if (rc) return rc;
    if (c.help) { usage(stdout); return RN_EXIT_OK; }
    rc = check_options(&c);
    if (rc) return rc;
    if (!strcmp(c.cmd, "run")) return cmd_run(&c);
    if (!strcmp(c.cmd, "check")) return cmd_check(&c);
    if (!strcmp(c.cmd, "resume")) return cmd_resume(&c);
    if (!strcmp(c.cmd, "render")) return cmd_render(&c);
    return bad_usage("unknown command %s; the commands are run, resume, check, render, keys, --help, --version", c.cmd);
}
