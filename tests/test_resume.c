/* Tests of checkpoints and `ibm resume` (examples/ibm.c, runner/scene.h):
   a run killed with SIGKILL at several moments and resumed ends with the
   same files, byte for byte (the wall-time columns of stats.csv aside), and
   the same state (checkpoint.bin with its timers masked) as the run that
   was never stopped; checkpoints that cannot be resumed (corrupt, truncated,
   of another format version, of another scene, outputs cut short, none at
   all) are refused with exit code 2 and change nothing.

   The independent expectation is the uninterrupted run of the same scene:
   the runner is deterministic (same seed, same bits), so any difference is
   a resume that lost or duplicated something. */
#define _POSIX_C_SOURCE 200809L
#include <stdarg.h>
#include <stddef.h>
#include <setjmp.h>
#include <stdint.h>
#include <cmocka.h>

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <math.h>
#include <errno.h>
#include <signal.h>
#include <time.h>
#include <unistd.h>
#include <fcntl.h>
#include <dirent.h>
#include <sys/stat.h>
#include <sys/types.h>
#include <sys/wait.h>

#define IBM_IMPLEMENTATION           /* ibm_crc32, to re-seal a checkpoint edited on purpose */
#include "ibm.h"

static char g_ibm[1024];
static char g_tmp[256];

/* The scene: tests/scenes/tiny.ini with the solver, and from t = 12000 s a
   shear flow through an open x boundary without EPS adhesion, so that
   detachment.csv gets rows and the flow starts mid-run (its state must
   survive a checkpoint). 36 steps, a checkpoint every 3, a snapshot every 5. */
#define SCENE_ARGS "tests/scenes/tiny.ini", "--quiet", "--checkpoint-every", "3", \
    "--set", "grid.mode=solve", "--set", "run.stop_time=36000", "--set", "flow.shear_rate=5", \
    "--set", "flow.start_time=12000", "--set", "domain.boundary_x=open", "--set", "mechanics.k_eps=0", \
    "--set", "output.png_width=64"
#define ROWS 37                      /* stats.csv rows: step 0 and 36 steps */

/* The floc scene: tiny.ini without a substratum, 8 HET cells in a cluster,
   the bulk held on all six faces, and from t = 16000 s a shear about the
   floc's centre without EPS adhesion, a fixed 0.02 s of mechanics per step,
   so that the floc breaks up and flocs.csv gets splits and merges: the floc
   tracker's state (the last step's labels, the cumulative counts) and
   flocs.csv must survive a checkpoint. 24 steps, a checkpoint every 3. */
static const char *const g_floc_args[] = {
    "tests/scenes/tiny.ini", "--quiet", "--checkpoint-every", "3", "--set", "domain.substratum=false",
    "--set", "inoculum.layout=cluster", "--set", "inoculum.het=8", "--set", "grid.mode=solve", "--set", "grid.supply=all",
    "--set", "run.stop_time=24000", "--set", "flow.shear_rate=50", "--set", "flow.start_time=16000",
    "--set", "flow.rest_height=16e-6", "--set", "flow.advection=false", "--set", "flow.mechanics_time=0.02",
    "--set", "mechanics.k_eps=0", "--set", "output.png_width=64", NULL };
#define FLOC_ROWS 25                 /* step 0 and 24 steps */

/* Implicit steps under flow: tiny.ini with an open x boundary, a bed of the
   bottom layer and from t = 12000 s 0.5 s of flow per step in two
   backward-Euler steps ([flow] implicit_dt): the anchors are set afresh at
   every step, so nothing of them may leak across a checkpoint. 20 steps. */
static const char *const g_impl_args[] = {
    "tests/scenes/tiny.ini", "--quiet", "--checkpoint-every", "3", "--set", "domain.boundary_x=open",
    "--set", "run.stop_time=20000", "--set", "flow.shear_rate=1", "--set", "flow.start_time=12000",
    "--set", "flow.mechanics_time=0.5", "--set", "flow.implicit_dt=0.25", "--set", "flow.anchor_height=0.6e-6",
    "--set", "output.png_width=64", NULL };
#define IMPL_ROWS 21                 /* step 0 and 20 steps */
static const char *const *g_args;    /* start_run runs this scene (NULL: SCENE_ARGS) */

/* ---- helpers ------------------------------------------------------------- */

static char *slurp(const char *path, size_t *len)
{
    FILE *f = fopen(path, "rb");
    char *buf;
    long n;
    if (!f) return NULL;
    fseek(f, 0, SEEK_END);
    n = ftell(f);
    fseek(f, 0, SEEK_SET);
    buf = (char *)malloc((size_t)n + 1);
    if (fread(buf, 1, (size_t)n, f) != (size_t)n) { free(buf); fclose(f); return NULL; }
    fclose(f);
    buf[n] = '\0';
    if (len) *len = (size_t)n;
    return buf;
}

static void spit(const char *path, const void *data, size_t n)
{
    FILE *f = fopen(path, "wb");
    assert_non_null(f);
    assert_int_equal(fwrite(data, 1, n, f), n);
    fclose(f);
}

/* `build/ibm ARGS`, its exit code; stdout and stderr into *out (may be NULL) */
static int run_ibm(char **out, const char *fmt, ...)
{
    char args[2048], cmd[4096], log[600];
    va_list ap;
    int st;
    va_start(ap, fmt);
    vsnprintf(args, sizeof args, fmt, ap);
    va_end(ap);
    snprintf(log, sizeof log, "%s/last.log", g_tmp);
    snprintf(cmd, sizeof cmd, "%s %s > %s 2>&1", g_ibm, args, log);
    st = system(cmd);
    if (out) *out = slurp(log, NULL);
    return WIFEXITED(st) ? WEXITSTATUS(st) : -1;
}

/* The run of the scene into dir as a child process (stdout, stderr to a log). */
static pid_t start_run(const char *dir)
{
    pid_t pid = fork();
    assert_true(pid >= 0);
    if (pid == 0) {
        char log[600];
        int fd;
        snprintf(log, sizeof log, "%s.log", dir);
        fd = open(log, O_WRONLY | O_CREAT | O_TRUNC, 0666);
        if (fd >= 0) { dup2(fd, 1); dup2(fd, 2); close(fd); }
        if (g_args) {
            const char *argv[64];
            int n = 0, k;
            argv[n++] = "ibm"; argv[n++] = "run";
            for (k = 0; g_args[k]; k++) argv[n++] = g_args[k];
            argv[n++] = "--out"; argv[n++] = dir; argv[n] = NULL;
            execv(g_ibm, (char *const *)argv);
        } else
            execl(g_ibm, "ibm", "run", SCENE_ARGS, "--out", dir, (char *)NULL);
        _exit(127);
    }
    return pid;
}

static pid_t start_resume(const char *dir)
{
    pid_t pid = fork();
    assert_true(pid >= 0);
    if (pid == 0) {
        char log[600];
        int fd;
        snprintf(log, sizeof log, "%s.resume.log", dir);
        fd = open(log, O_WRONLY | O_CREAT | O_APPEND, 0666);
        if (fd >= 0) { dup2(fd, 1); dup2(fd, 2); close(fd); }
        execl(g_ibm, "ibm", "resume", dir, "--quiet", (char *)NULL);
        _exit(127);
    }
    return pid;
}

static int lines_of(const char *path)
{
    char *doc = slurp(path, NULL), *p;
    int n = 0;
    if (!doc) return 0;
    for (p = doc; *p; p++) n += *p == '\n';
    free(doc);
    return n;
}

/* The value of column name in the last row of a CSV file (NaN if absent). */
static double last_field(const char *path, const char *name)
{
    char *doc = slurp(path, NULL), *row, *p;
    double v = NAN;
    int col = 0, k;
    size_t len = strlen(name);
    if (!doc) return v;
    for (p = doc; *p && *p != '\n'; col++) {           /* the header: find the column */
        if (!strncmp(p, name, len) && (p[len] == ',' || p[len] == '\n')) break;
        while (*p && *p != ',' && *p != '\n') p++;
        if (*p == ',') p++;
    }
    row = doc + strlen(doc);
    while (row > doc && row[-1] == '\n') row--;
    while (row > doc && row[-1] != '\n') row--;       /* the start of the last row */
    if (*p && *p != '\n' && row > doc) {
        for (k = 0; k < col && *row; row++) k += *row == ',';
        v = strtod(row, NULL);
    }
    free(doc);
    return v;
}

static void sleep_us(long us)
{
    struct timespec ts;
    ts.tv_sec = us / 1000000;
    ts.tv_nsec = (us % 1000000) * 1000;
    nanosleep(&ts, NULL);
}

/* Kills pid with SIGKILL once dir/stats.csv holds `rows` lines (header
   included) and another extra_us have passed, or when it has ended by
   itself. Returns 1 if it was killed, 0 if it had finished. */
static int kill_after_rows(pid_t pid, const char *dir, int rows, long extra_us)
{
    char path[600];
    int st;
    snprintf(path, sizeof path, "%s/stats.csv", dir);
    for (;;) {
        pid_t w = waitpid(pid, &st, WNOHANG);
        if (w == pid) return 0;
        if (lines_of(path) >= rows) break;
        sleep_us(200);
    }
    if (extra_us) sleep_us(extra_us);
    kill(pid, SIGKILL);
    assert_int_equal(waitpid(pid, &st, 0), pid);
    return WIFSIGNALED(st) && WTERMSIG(st) == SIGKILL;
}

/* Cuts every line of a stats.csv at its first wall_ column (they are the last four). */
static void strip_wall(char *csv)
{
    char *hdr = strstr(csv, ",wall_biology");
    int cut = 0, c;
    char *p, *q;
    assert_non_null(hdr);
    for (p = csv; p < hdr; p++) if (*p == ',') cut++;
    for (p = q = csv; *p; ) {
        c = 0;
        while (*p && *p != '\n') {
            if (*p == ',' && ++c > cut) { while (*p && *p != '\n') p++; break; }
            *q++ = *p++;
        }
        if (*p == '\n') *q++ = *p++;
    }
    *q = '\0';
}

/* The timers in a checkpoint: the phases' wall seconds of the WRLD section
   (ibm_world_snapshot: header 32 bytes, section header 16, then seed, step,
   time, solute and group counts, agents, next id (48 bytes), the two
   ledgers, the phase count, and per phase name[16], calls, seconds) and the
   CRC over them (the last 4 bytes). Zeroed, the rest is the state. */
static void mask_timers(unsigned char *b, size_t n)
{
    size_t at = 32 + 16 + 48 + 2 * sizeof(ibm_ledger);
    uint32_t nph, k;
    assert_true(n > at + 4);
    assert_memory_equal(b + 32, "WRLD", 4);
    memcpy(&nph, b + at, 4);
    assert_true(nph >= 1 && nph <= 8);
    at += 4;
    for (k = 0; k < nph; k++) memset(b + at + 32 * k + 24, 0, 8);
    memset(b + n - 4, 0, 4);
}

/* Every file of a (recursively), except the checkpoint, equals the one of b;
   b holds no other file. Returns the number of files compared. */
static int same_tree(const char *a, const char *b, const char *sub)
{
    char pa[1024], pb[1024];
    DIR *d;
    struct dirent *e;
    int files = 0, nb = 0;
    snprintf(pa, sizeof pa, "%s%s%s", a, *sub ? "/" : "", sub);
    d = opendir(pa);
    assert_non_null(d);
    while ((e = readdir(d)) != NULL) {
        char rel[512], *fa, *fb;
        size_t la, lb;
        struct stat st;
        if (e->d_name[0] == '.') continue;
        snprintf(rel, sizeof rel, "%s%s%s", sub, *sub ? "/" : "", e->d_name);
        snprintf(pa, sizeof pa, "%s/%s", a, rel);
        snprintf(pb, sizeof pb, "%s/%s", b, rel);
        assert_int_equal(stat(pa, &st), 0);
        if (S_ISDIR(st.st_mode)) { files += same_tree(a, b, rel); continue; }
        fa = slurp(pa, &la);
        fb = slurp(pb, &lb);
        if (!fb) fprintf(stderr, "%s is missing after the resume\n", pb);
        assert_non_null(fa);
        assert_non_null(fb);
        if (!strcmp(e->d_name, "stats.csv")) { strip_wall(fa); strip_wall(fb); la = strlen(fa); lb = strlen(fb); }
        if (!strcmp(e->d_name, "checkpoint.bin")) { mask_timers((unsigned char *)fa, la); mask_timers((unsigned char *)fb, lb); }
        if (la != lb || memcmp(fa, fb, la)) fprintf(stderr, "%s differs from the uninterrupted run's (%zu and %zu bytes)\n", pb, la, lb);
        assert_true(la == lb && memcmp(fa, fb, la) == 0);
        free(fa);
        free(fb);
        files++;
    }
    closedir(d);
    /* nothing extra in b (no duplicate snapshot, no leftover temporary file) */
    snprintf(pb, sizeof pb, "%s%s%s", b, *sub ? "/" : "", sub);
    d = opendir(pb);
    assert_non_null(d);
    while ((e = readdir(d)) != NULL) {
        struct stat st;
        char pat[1400];
        if (e->d_name[0] == '.') continue;
        snprintf(pat, sizeof pat, "%s/%s", pb, e->d_name);
        if (stat(pat, &st) == 0 && !S_ISDIR(st.st_mode)) nb++;
    }
    closedir(d);
    snprintf(pa, sizeof pa, "%s%s%s", a, *sub ? "/" : "", sub);
    d = opendir(pa);
    while ((e = readdir(d)) != NULL) {
        struct stat st;
        char pat[1400];
        if (e->d_name[0] == '.') continue;
        snprintf(pat, sizeof pat, "%s/%s", pa, e->d_name);
        if (stat(pat, &st) == 0 && !S_ISDIR(st.st_mode)) nb--;
    }
    closedir(d);
    if (nb != 0) fprintf(stderr, "%s holds %d files more than the uninterrupted run's\n", pb, nb);
    assert_int_equal(nb, 0);
    return files;
}

static char g_ref[512];

static void reference_run(void)
{
    pid_t pid;
    int st;
    if (g_ref[0]) return;
    snprintf(g_ref, sizeof g_ref, "%s/ref", g_tmp);
    pid = start_run(g_ref);
    assert_int_equal(waitpid(pid, &st, 0), pid);
    assert_true(WIFEXITED(st) && WEXITSTATUS(st) == 0);
    {
        char path[600];
        snprintf(path, sizeof path, "%s/stats.csv", g_ref);
        assert_int_equal(lines_of(path), 1 + ROWS);
        snprintf(path, sizeof path, "%s/detachment.csv", g_ref);
        assert_true(lines_of(path) > 5);       /* the scene does detach: the file is exercised */
    }
}

/* ---- killed and resumed --------------------------------------------------- */

static void test_kill_and_resume(void **state)
{
    /* stats.csv lines (header + rows) at which to kill, and a further delay
       that moves the kill about within a step */
    static const int at_rows[] = { 1, 2, 5, 9, 14, 20, 27, 33, 37 };
    static const long extra[] = { 0, 300, 0, 1500, 700, 0, 2500, 400, 0 };
    int c, killed = 0, compared = 0;
    (void)state;
    reference_run();
    for (c = 0; c < (int)(sizeof at_rows / sizeof at_rows[0]); c++) {
        char dir[512], ck[600], *out = NULL;
        pid_t pid;
        int rc, tries = 0;
        snprintf(dir, sizeof dir, "%s/kill_%d", g_tmp, c);
        pid = start_run(dir);
        killed += kill_after_rows(pid, dir, at_rows[c], extra[c]);
        snprintf(ck, sizeof ck, "%s/checkpoint.bin", dir);
        if (access(ck, F_OK) != 0) {
            /* killed before the first checkpoint (step 0): resume refuses, changes nothing */
            rc = run_ibm(&out, "resume %s", dir);
            assert_int_equal(rc, 2);
            assert_non_null(strstr(out, "no checkpoint"));
            free(out);
            pid = start_run(dir);                 /* the remedy: run it again */
            killed += kill_after_rows(pid, dir, at_rows[c] + 3, extra[c]);
        }
        /* resume; the third case is killed once more while resuming */
        for (;;) {
            pid = start_resume(dir);
            if (c == 3 && tries++ == 0 && kill_after_rows(pid, dir, at_rows[c] + 8, 900)) { killed++; continue; }
            {
                int st;
                assert_int_equal(waitpid(pid, &st, 0), pid);
                if (!(WIFEXITED(st) && WEXITSTATUS(st) == 0)) {
                    char log[600];
                    snprintf(log, sizeof log, "%s.resume.log", dir);
                    out = slurp(log, NULL);
                    fprintf(stderr, "resume of %s failed: %s\n", dir, out ? out : "");
                    free(out);
                }
                assert_true(WIFEXITED(st) && WEXITSTATUS(st) == 0);
            }
            break;
        }
        compared += same_tree(g_ref, dir, "");
    }
    /* most kills landed inside the run (the last case may find it done) */
    fprintf(stderr, "test_resume: %d kills, %d files compared\n", killed, compared);
    assert_true(killed >= 6);
    assert_true(compared >= 9 * 10);
}

/* A scene run once to the end (ref), then killed at each of n stats.csv
   line counts (plus a delay that moves the kill within a step) and resumed:
   every file equals the uninterrupted run's. */
static void kill_resume_compare(const char *const *args, const char *name, int rows, const int *at_rows, const long *extra,
                                int n, int *killed, int *compared)
{
    char ref[512], path[600];
    int c, st;
    pid_t pid;
    g_args = args;
    snprintf(ref, sizeof ref, "%s/%s_ref", g_tmp, name);
    pid = start_run(ref);
    assert_int_equal(waitpid(pid, &st, 0), pid);
    assert_true(WIFEXITED(st) && WEXITSTATUS(st) == 0);
    snprintf(path, sizeof path, "%s/stats.csv", ref);
    assert_int_equal(lines_of(path), 1 + rows);
    for (c = 0; c < n; c++) {
        char dir[512];
        snprintf(dir, sizeof dir, "%s/%s_kill_%d", g_tmp, name, c);
        pid = start_run(dir);
        *killed += kill_after_rows(pid, dir, at_rows[c], extra[c]);
        pid = start_resume(dir);
        assert_int_equal(waitpid(pid, &st, 0), pid);
        assert_true(WIFEXITED(st) && WEXITSTATUS(st) == 0);
        *compared += same_tree(ref, dir, "");
    }
    g_args = NULL;
}

/* The floc scene killed before the flow, just after it started and late in
   it, and resumed: flocs.csv and the floc columns of stats.csv are those of
   the uninterrupted run. */
static void test_kill_and_resume_flocs(void **state)
{
    static const int at_rows[] = { 6, 19, 24 };
    static const long extra[] = { 200, 0, 900 };
    char path[600];
    int killed = 0, compared = 0;
    (void)state;
    kill_resume_compare(g_floc_args, "floc", FLOC_ROWS, at_rows, extra, 3, &killed, &compared);
    snprintf(path, sizeof path, "%s/floc_ref/flocs.csv", g_tmp);
    assert_true(lines_of(path) > 10);          /* the floc breaks up: the events are exercised */
    fprintf(stderr, "test_resume (flocs): %d kills, %d files compared\n", killed, compared);
    assert_true(killed >= 2);
    assert_true(compared >= 3 * 10);
}

/* Implicit steps killed before the flow, at its start and late in it, and
   resumed: the same files as the uninterrupted run. */
static void test_kill_and_resume_implicit(void **state)
{
    static const int at_rows[] = { 8, 15, 19 };
    static const long extra[] = { 300, 0, 600 };
    char path[600];
    int killed = 0, compared = 0;
    (void)state;
    kill_resume_compare(g_impl_args, "impl", IMPL_ROWS, at_rows, extra, 3, &killed, &compared);
    /* the flow ran, in implicit steps: the last step is under shear and its
       relaxation took FIRE iterations */
    snprintf(path, sizeof path, "%s/impl_ref/stats.csv", g_tmp);
    assert_true(last_field(path, "shear_rate") == 1);
    assert_true(last_field(path, "relax_steps") > 0);
    fprintf(stderr, "test_resume (implicit): %d kills, %d files compared\n", killed, compared);
    assert_true(killed >= 2);
    assert_true(compared >= 3 * 10);
}

/* Resuming a run that finished changes nothing and says so. */
static void test_resume_finished_run(void **state)
{
    char *out = NULL, path[600], *before, *after;
    size_t lb, la;
    (void)state;
    reference_run();
    snprintf(path, sizeof path, "%s/stats.csv", g_ref);
    before = slurp(path, &lb);
    assert_int_equal(run_ibm(&out, "resume %s", g_ref), 0);
    assert_non_null(strstr(out, "finished"));
    free(out);
    after = slurp(path, &la);
    assert_true(la == lb && memcmp(before, after, la) == 0);
    free(before);
    free(after);
}

/* ---- checkpoints that cannot be resumed: exit 2, nothing changed ------------- */

/* A run stopped after its checkpoint at step 9 (killed once stats.csv has
   the row of step 10), copied to dir. */
static void stopped_run(const char *name, char *dir, size_t n)
{
    static char base[512];
    char cmd[2048];
    if (!base[0]) {
        pid_t pid;
        snprintf(base, sizeof base, "%s/stopped", g_tmp);
        pid = start_run(base);
        assert_int_equal(kill_after_rows(pid, base, 1 + 11, 0), 1);
    }
    snprintf(dir, n, "%s/%s", g_tmp, name);
    snprintf(cmd, sizeof cmd, "rm -rf '%s' && cp -a '%s' '%s'", dir, base, dir);
    assert_int_equal(system(cmd), 0);
}

typedef struct tree_copy { char *data[64]; size_t len[64]; char name[64][256]; int n; } tree_copy;

static void read_tree(const char *dir, tree_copy *t)
{
    DIR *d = opendir(dir);
    struct dirent *e;
    assert_non_null(d);
    t->n = 0;
    while ((e = readdir(d)) != NULL) {
        char p[1024];
        struct stat st;
        if (e->d_name[0] == '.') continue;
        snprintf(p, sizeof p, "%s/%s", dir, e->d_name);
        if (stat(p, &st) != 0 || S_ISDIR(st.st_mode)) continue;
        assert_true(t->n < 64);
        snprintf(t->name[t->n], sizeof t->name[t->n], "%s", e->d_name);
        t->data[t->n] = slurp(p, &t->len[t->n]);
        t->n++;
    }
    closedir(d);
}

/* dir holds exactly the files of t, with the same bytes. */
static void assert_unchanged(const char *dir, tree_copy *t)
{
    tree_copy now;
    int i, j;
    read_tree(dir, &now);
    assert_int_equal(now.n, t->n);
    for (i = 0; i < t->n; i++) {
        for (j = 0; j < now.n && strcmp(now.name[j], t->name[i]); j++) {}
        assert_true(j < now.n);
        if (now.len[j] != t->len[i] || memcmp(now.data[j], t->data[i], t->len[i]))
            fprintf(stderr, "%s/%s was changed by a refused resume\n", dir, t->name[i]);
        assert_true(now.len[j] == t->len[i] && memcmp(now.data[j], t->data[i], t->len[i]) == 0);
    }
    for (i = 0; i < t->n; i++) { free(t->data[i]); free(now.data[i]); }
}

static void expect_refused(const char *dir, const char *const *want)
{
    tree_copy t;
    char *out = NULL;
    int rc, k;
    read_tree(dir, &t);
    rc = run_ibm(&out, "resume %s", dir);
    assert_non_null(out);
    if (rc != 2) fprintf(stderr, "resume said: %s\n", out);
    assert_int_equal(rc, 2);
    for (k = 0; want[k]; k++) {
        if (!strstr(out, want[k])) fprintf(stderr, "missing \"%s\" in: %s\n", want[k], out);
        assert_non_null(strstr(out, want[k]));
    }
    free(out);
    assert_unchanged(dir, &t);
}

static unsigned char *read_ckpt(const char *dir, size_t *n)
{
    char p[600];
    snprintf(p, sizeof p, "%s/checkpoint.bin", dir);
    return (unsigned char *)slurp(p, n);
}

static void write_ckpt(const char *dir, const unsigned char *b, size_t n)
{
    char p[600];
    snprintf(p, sizeof p, "%s/checkpoint.bin", dir);
    spit(p, b, n);
}

/* Re-seals a checkpoint edited on purpose (the CRC over all but its last 4 bytes). */
static void reseal(unsigned char *b, size_t n)
{
    uint32_t crc = ibm_crc32(0, b, n - 4);
    memcpy(b + n - 4, &crc, 4);
}

static void test_refuse_corrupt_checkpoint(void **state)
{
    static const char *const want[] = { "bad checksum", "cannot be resumed", "checkpoint.bin", NULL };
    char dir[512];
    unsigned char *b;
    size_t n;
    (void)state;
    stopped_run("corrupt", dir, sizeof dir);
    b = read_ckpt(dir, &n);
    b[n / 2] ^= 0x10;                          /* one bit of the agents */
    write_ckpt(dir, b, n);
    expect_refused(dir, want);
    free(b);
}

static void test_refuse_truncated_checkpoint(void **state)
{
    static const char *const want[] = { "truncated", "cannot be resumed", NULL };
    char dir[512];
    unsigned char *b;
    size_t n;
    (void)state;
    stopped_run("truncated", dir, sizeof dir);
    b = read_ckpt(dir, &n);
    write_ckpt(dir, b, n - 100);               /* as a disk full or a copy cut short would leave it */
    expect_refused(dir, want);
    free(b);
}

static void test_refuse_other_version(void **state)
{
    static const char *const want[] = { "format version 99", "this build reads version", NULL };
    char dir[512];
    unsigned char *b;
    size_t n;
    uint32_t v = 99;
    (void)state;
    stopped_run("version", dir, sizeof dir);
    b = read_ckpt(dir, &n);
    memcpy(b + 8, &v, 4);                      /* the format field after the 8-byte magic */
    reseal(b, n);                              /* a valid file of another version */
    write_ckpt(dir, b, n);
    expect_refused(dir, want);
    free(b);
}

static void test_refuse_not_a_checkpoint(void **state)
{
    static const char *const want[] = { "not an ibm snapshot", NULL };
    char dir[512];
    static const char junk[] = "this is not a checkpoint, but it is long enough to be read as one.....";
    (void)state;
    stopped_run("junk", dir, sizeof dir);
    write_ckpt(dir, (const unsigned char *)junk, sizeof junk);
    expect_refused(dir, want);
}

static void test_refuse_no_checkpoint(void **state)
{
    static const char *const want[] = { "no checkpoint", "--checkpoint-every", NULL };
    static const char *const want2[] = { "not the output directory of a run", NULL };
    char dir[512], p[600];
    (void)state;
    stopped_run("nockpt", dir, sizeof dir);
    snprintf(p, sizeof p, "%s/checkpoint.bin", dir);
    assert_int_equal(unlink(p), 0);
    expect_refused(dir, want);
    snprintf(p, sizeof p, "%s/scene.resolved.ini", dir);
    assert_int_equal(unlink(p), 0);
    expect_refused(dir, want2);
    {   /* the parent of replicates: each is resumed on its own */
        static const char *const want3[] = { "holds replicates", "rep-K", NULL };
        char rep[600], cmd[2000];
        snprintf(rep, sizeof rep, "%s/reps", g_tmp);
        snprintf(cmd, sizeof cmd, "mkdir -p '%s/rep-1' && cp '%s/../stopped/scene.resolved.ini' '%s/rep-1/'", rep, dir, rep);
        assert_int_equal(system(cmd), 0);
        expect_refused(rep, want3);
    }
}

static void test_refuse_changed_scene(void **state)
{
    static const char *const want[] = { "another scene.resolved.ini", NULL };
    char dir[512], p[600];
    FILE *f;
    (void)state;
    stopped_run("scene", dir, sizeof dir);
    snprintf(p, sizeof p, "%s/scene.resolved.ini", dir);
    f = fopen(p, "a");
    assert_non_null(f);
    fprintf(f, "# edited\n");                  /* even a comment: the checkpoint belongs to the file it ran */
    fclose(f);
    expect_refused(dir, want);
}

static void test_refuse_outputs_cut_short(void **state)
{
    static const char *const want[] = { "stats.csv has", "the checkpoint counted", NULL };
    char dir[512], p[600];
    (void)state;
    stopped_run("short", dir, sizeof dir);
    snprintf(p, sizeof p, "%s/stats.csv", dir);
    assert_int_equal(truncate(p, 100), 0);
    expect_refused(dir, want);
}

/* A checkpoint whose checksum is right but whose state holds NaN (written by
   a broken build, or edited): refused naming the agent and the quantity, or
   the solute and the voxel. Offsets as in mask_timers. */
static void test_refuse_not_finite_state(void **state)
{
    static const char *const want_agent[] = { "agent id", ": x = ", "is not finite", "cannot be resumed", NULL };
    static const char *const want_field[] = { "solute S at voxel (0, 0, 0)", "is not finite", "cannot be resumed", NULL };
    char dir[512];
    unsigned char *b;
    size_t n, at;
    uint32_t nph;
    uint64_t wrld_len;
    double nan_value = strtod("nan", NULL);
    (void)state;
    stopped_run("nan_agent", dir, sizeof dir);
    b = read_ckpt(dir, &n);
    at = 32 + 16 + 48 + 2 * sizeof(ibm_ledger);
    memcpy(&nph, b + at, 4);
    at += 4 + 32 * (size_t)nph;                /* x[0] of the pool */
    memcpy(b + at, &nan_value, 8);
    reseal(b, n);
    write_ckpt(dir, b, n);
    expect_refused(dir, want_agent);
    free(b);
    stopped_run("nan_field", dir, sizeof dir);
    b = read_ckpt(dir, &n);
    memcpy(&wrld_len, b + 32 + 8, 8);
    at = 32 + 16 + (size_t)wrld_len;           /* the GRID section: header, 5 dimensions, then the fields */
    assert_memory_equal(b + at, "GRID", 4);
    memcpy(b + at + 16 + 20, &nan_value, 8);
    reseal(b, n);
    write_ckpt(dir, b, n);
    expect_refused(dir, want_field);
    free(b);
}

static void test_refuse_options(void **state)
{
    char *out = NULL, dir[512];
    (void)state;
    stopped_run("opts", dir, sizeof dir);
    assert_int_equal(run_ibm(&out, "resume %s --set run.seed=3", dir), 2);
    assert_non_null(strstr(out, "resume takes only"));
    free(out);
    assert_int_equal(run_ibm(&out, "resume"), 2);
    assert_non_null(strstr(out, "resume needs"));
    free(out);
    assert_int_equal(run_ibm(&out, "run tests/scenes/tiny.ini --checkpoint-every 0"), 2);
    assert_non_null(strstr(out, "--checkpoint-every 0"));
    free(out);
}

/* The floc tracker's section with a label beyond its number of flocs (the
   CRC re-sealed, so only the section's own check can catch it). */
static void test_refuse_bad_floc_section(void **state)
{
    static const char *const want[] = { "flocs: a label beyond the number of flocs", "cannot be resumed", NULL };
    char dir[512];
    unsigned char *b, *f = NULL;
    size_t n, k;
    uint64_t u[5];
    uint32_t bad = 0xffffffffu;
    pid_t pid;
    (void)state;
    g_args = g_floc_args;
    snprintf(dir, sizeof dir, "%s/floc_bad", g_tmp);
    pid = start_run(dir);
    assert_int_equal(kill_after_rows(pid, dir, 1 + 11, 0), 1);
    g_args = NULL;
    b = read_ckpt(dir, &n);
    assert_non_null(b);
    for (k = 0; k + 4 <= n; k++) if (!memcmp(b + k, "FLOC", 4)) { f = b + k; break; }
    assert_non_null(f);
    /* tag, version (4), length (8); have_prev, n, n_flocs, splits, merges; ids; labels */
    memcpy(u, f + 16, sizeof u);
    assert_true(u[0] == 1 && u[1] > 8 && u[2] >= 1);
    memcpy(f + 16 + sizeof u + u[1] * 8, &bad, 4);
    reseal(b, n);
    write_ckpt(dir, b, n);
    expect_refused(dir, want);
    free(b);
}

/* ---- setup ------------------------------------------------------------------- */

/* ---- a run from another run's checkpoint (ibm run --from SRC) ------------ */

/* The value of column name in the data row of a stats.csv whose step is
   step (NaN if there is none). */
static double field_at(const char *path, const char *name, long step)
{
    char *doc = slurp(path, NULL), *p, *row;
    double v = NAN;
    int col = 0, k;
    size_t len = strlen(name);
    if (!doc) return v;
    for (p = doc; *p && *p != '\n'; col++) {
        if (!strncmp(p, name, len) && (p[len] == ',' || p[len] == '\n')) break;
        while (*p && *p != ',' && *p != '\n') p++;
        if (*p == ',') p++;
    }
    for (row = strchr(doc, '\n'); row && row[1]; row = strchr(row + 1, '\n')) {
        char *r = row + 1;
        if (strtol(r, NULL, 10) != step) continue;
        for (k = 0; k < col && *r && *r != '\n'; r++) k += *r == ',';
        v = strtod(r, NULL);
        break;
    }
    free(doc);
    return v;
}

/* The text of a stats.csv from the row of step `from` on, without the wall columns. */
static char *rows_from(const char *path, long from)
{
    char *doc = slurp(path, NULL), *row, *out;
    assert_non_null(doc);
    strip_wall(doc);
    for (row = strchr(doc, '\n'); row && row[1] && strtol(row + 1, NULL, 10) != from; row = strchr(row + 1, '\n')) {}
    assert_non_null(row);
    out = strdup(row + 1);
    free(doc);
    return out;
}

/* The last frame of a LAMMPS dump. */
static char *last_frame(const char *path)
{
    char *doc = slurp(path, NULL), *p, *last = NULL, *out;
    assert_non_null(doc);
    for (p = doc; (p = strstr(p, "ITEM: TIMESTEP")) != NULL; p++) last = p;
    assert_non_null(last);
    out = strdup(last);
    free(doc);
    return out;
}

/* One grown film, two flows: the reference scene (shear 5 1/s from
   t = 12000 s) against a branch started from the step-9 checkpoint of a
   run of the same scene with another shear rate (2 1/s) stopped at step 9,
   before its flow began. The state at step 9 does not depend on the shear
   rate, so the branch must give the bits of the reference run from step 10
   on: every stats.csv row (the wall columns aside), every detachment event
   and the last dump frame. Its first row is the state at step 9 (agents,
   mass, height, detachment counts as the reference's). The branch is also
   killed once and resumed from its own checkpoints, and ends the same. */
static void test_fork(void **state)
{
    static char src[512], fork_dir[512], killed[512];
    static const char *args[64];
    static const char *const common[] = { SCENE_ARGS, NULL };
    char p[600], q[600], *a, *b, cmd[4096];
    int rc, k, n = 0;
    static const char *const cols[] = { "agents", "total_mass", "max_height", "biofilm_volume", "detach_events", NULL };
    (void)state;
    reference_run();
    snprintf(src, sizeof src, "%s/fork_src", g_tmp);
    snprintf(cmd, sizeof cmd, "run tests/scenes/tiny.ini --quiet --checkpoint-every 3 --set grid.mode=solve --set run.stop_time=9000 "
             "--set flow.shear_rate=2 --set flow.start_time=12000 --set domain.boundary_x=open --set mechanics.k_eps=0 "
             "--set output.png_width=64 --out %s", src);
    assert_int_equal(run_ibm(NULL, "%s", cmd), 0);
    snprintf(p, sizeof p, "%s/stats.csv", src);
    assert_int_equal(lines_of(p), 1 + 10);                 /* steps 0..9: the flow never started */
    assert_true(field_at(p, "shear_rate", 9) == 0);
    /* the branch: the reference's own arguments plus --from */
    for (k = 0; common[k]; k++) args[n++] = common[k];
    args[n++] = "--from"; args[n++] = src; args[n] = NULL;
    snprintf(fork_dir, sizeof fork_dir, "%s/fork", g_tmp);
    g_args = args;
    {
        pid_t pid = start_run(fork_dir);
        int st;
        assert_int_equal(waitpid(pid, &st, 0), pid);
        assert_true(WIFEXITED(st) && WEXITSTATUS(st) == 0);
    }
    snprintf(p, sizeof p, "%s/stats.csv", g_ref);
    snprintf(q, sizeof q, "%s/stats.csv", fork_dir);
    assert_int_equal(lines_of(q), 1 + (ROWS - 9));          /* step 9, then 10..36 */
    for (k = 0; cols[k]; k++) assert_true(field_at(q, cols[k], 9) == field_at(p, cols[k], 9));
    a = rows_from(p, 10);
    b = rows_from(q, 10);
    assert_string_equal(a, b);
    free(a); free(b);
    snprintf(p, sizeof p, "%s/detachment.csv", g_ref);
    snprintf(q, sizeof q, "%s/detachment.csv", fork_dir);
    a = slurp(p, NULL); b = slurp(q, NULL);
    assert_non_null(a); assert_non_null(b);
    assert_true(lines_of(p) > 5);
    assert_string_equal(a, b);
    free(a); free(b);
    snprintf(p, sizeof p, "%s/agents.lammpstrj", g_ref);
    snprintf(q, sizeof q, "%s/agents.lammpstrj", fork_dir);
    a = last_frame(p); b = last_frame(q);
    assert_string_equal(a, b);
    free(a); free(b);
    /* the source is read only */
    snprintf(p, sizeof p, "%s/stats.csv", src);
    assert_int_equal(lines_of(p), 1 + 10);
    /* the branch killed after 12 rows (step 19) and resumed: the same files */
    snprintf(killed, sizeof killed, "%s/fork_killed", g_tmp);
    {
        pid_t pid = start_run(killed);
        rc = kill_after_rows(pid, killed, 1 + 12, 0);
        g_args = NULL;
        if (rc) {
            pid = start_resume(killed);
            {
                int st;
                assert_int_equal(waitpid(pid, &st, 0), pid);
                assert_true(WIFEXITED(st) && WEXITSTATUS(st) == 0);
            }
        }
    }
    g_args = NULL;
    snprintf(p, sizeof p, "%s/stats.csv", fork_dir);
    snprintf(q, sizeof q, "%s/stats.csv", killed);
    a = rows_from(p, 9); b = rows_from(q, 9);
    assert_string_equal(a, b);
    free(a); free(b);
}

/* The keys of SCENE_ARGS that a run from its checkpoint must repeat (its
   stop_time may differ). */
#define FORK_SETS "--set grid.mode=solve --set flow.shear_rate=5 --set flow.start_time=12000 " \
    "--set domain.boundary_x=open --set mechanics.k_eps=0 --set output.png_width=64"

/* `ibm run SCENE FORK_SETS --from SRC --out OUT EXTRA` exits 2 and says
   want1 and want2 (either may be ""); OUT, if it did not exist, still does not. */
static void expect_fork_refused(const char *scene, const char *src, const char *out_dir, const char *extra,
                                const char *want1, const char *want2)
{
    char *out = NULL;
    int existed = access(out_dir, F_OK) == 0;
    assert_int_equal(run_ibm(&out, "run %s " FORK_SETS " --from %s --out %s %s", scene, src, out_dir, extra), 2);
    if (!strstr(out, want1) || !strstr(out, want2)) fprintf(stderr, "runner said: %s\n", out);
    assert_non_null(strstr(out, want1));
    assert_non_null(strstr(out, want2));
    free(out);
    if (!existed) assert_int_equal(access(out_dir, F_OK), -1);
}

/* Refused with exit code 2, naming the cause, without creating the output
   directory or changing the source: a key that a continuation may not
   change (and which file and line set it), another seed, --replicates, a
   source without a checkpoint, a corrupt checkpoint, a source whose
   scene.resolved.ini was edited after its run, --out the source itself, a
   directory that is not a run, and --from given to check. */
static void test_refuse_fork(void **state)
{
    char src[512], out_dir[600], into_src[600], scene[600], p[600], *out = NULL;
    const char *tiny = "tests/scenes/tiny.ini";
    tree_copy t;
    size_t n;
    unsigned char *b;
    (void)state;
    stopped_run("fork_bad", src, sizeof src);
    snprintf(out_dir, sizeof out_dir, "%s/fork_bad_out", g_tmp);
    read_tree(src, &t);
    expect_fork_refused(tiny, src, out_dir, "--set mechanics.kn=2e-4", "mechanics.kn = 0.0002 (--set:", "may change only [flow], [output]");
    expect_fork_refused(tiny, src, out_dir, "--seed 5", "run.seed = 5 (--seed", "differs from 7");
    expect_fork_refused(tiny, src, out_dir, "--replicates 2", "continues one run: not with --replicates", "");
    snprintf(into_src, sizeof into_src, "%s/../fork_bad", src);   /* the source itself */
    expect_fork_refused(tiny, src, into_src, "", "the run would overwrite the state it starts from", "");
    assert_unchanged(src, &t);
    {   /* a changed key of the scene file names its line */
        char *doc = slurp(tiny, NULL), *at;
        FILE *f;
        assert_non_null(doc);
        snprintf(scene, sizeof scene, "%s/fork_other.ini", g_tmp);
        at = strstr(doc, "seed = 7");
        assert_non_null(at);
        f = fopen(scene, "w");
        assert_non_null(f);
        fwrite(doc, 1, (size_t)(at - doc), f);
        fprintf(f, "seed = 8%s", at + strlen("seed = 7"));
        fclose(f);
        free(doc);
        expect_fork_refused(scene, src, out_dir, "", "run.seed = 8", "fork_other.ini:");
    }
    assert_int_equal(run_ibm(&out, "check %s --from %s", tiny, src), 2);
    assert_non_null(strstr(out, "--from is an option of run"));
    free(out);
    /* a corrupt checkpoint */
    b = read_ckpt(src, &n);
    assert_non_null(b);
    b[n / 2] ^= 0x10;
    write_ckpt(src, b, n);
    expect_fork_refused(tiny, src, out_dir, "", "bad checksum", "its checkpoint is not valid");
    b[n / 2] ^= 0x10;
    write_ckpt(src, b, n);
    free(b);
    /* the source's scene edited after its run */
    snprintf(p, sizeof p, "%s/scene.resolved.ini", src);
    {
        FILE *f = fopen(p, "a");
        assert_non_null(f);
        fprintf(f, "# edited\n");
        fclose(f);
    }
    expect_fork_refused(tiny, src, out_dir, "", "another scene.resolved.ini", "");
    /* no checkpoint at all; no run at all */
    snprintf(p, sizeof p, "%s/checkpoint.bin", src);
    assert_int_equal(unlink(p), 0);
    expect_fork_refused(tiny, src, out_dir, "", "no checkpoint to start from", "");
    snprintf(p, sizeof p, "%s/nowhere", g_tmp);
    expect_fork_refused(tiny, p, out_dir, "", "is not the output directory of a run", "");
}

static int make_tmp(void **state)
{
    (void)state;
    snprintf(g_tmp, sizeof g_tmp, "/tmp/ibm_test_resume_XXXXXX");
    return mkdtemp(g_tmp) ? 0 : -1;
}

static int remove_tmp(void **state)
{
    char cmd[400];
    (void)state;
    snprintf(cmd, sizeof cmd, "rm -rf '%s'", g_tmp);
    return system(cmd) == 0 ? 0 : -1;
}

int main(int argc, char **argv)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_kill_and_resume),
        cmocka_unit_test(test_kill_and_resume_flocs),
        cmocka_unit_test(test_kill_and_resume_implicit),
        cmocka_unit_test(test_resume_finished_run),
        cmocka_unit_test(test_refuse_corrupt_checkpoint),
        cmocka_unit_test(test_refuse_truncated_checkpoint),
        cmocka_unit_test(test_refuse_other_version),
        cmocka_unit_test(test_refuse_not_a_checkpoint),
        cmocka_unit_test(test_refuse_no_checkpoint),
        cmocka_unit_test(test_refuse_changed_scene),
        cmocka_unit_test(test_refuse_outputs_cut_short),
        cmocka_unit_test(test_refuse_not_finite_state),
        cmocka_unit_test(test_refuse_options),
        cmocka_unit_test(test_refuse_bad_floc_section),
        cmocka_unit_test(test_fork),
        cmocka_unit_test(test_refuse_fork),
    };
    const char *slash = strrchr(argv[0], '/');
    (void)argc;
    if (slash) snprintf(g_ibm, sizeof g_ibm, "%.*s/ibm", (int)(slash - argv[0]), argv[0]);
    else snprintf(g_ibm, sizeof g_ibm, "./ibm");
    if (access(g_ibm, X_OK) != 0) {
        fprintf(stderr, "test_resume: %s is missing: build it first (make test builds it)\n", g_ibm);
        return 1;
    }
    return cmocka_run_group_tests_name("resume", tests, make_tmp, remove_tmp);
}
