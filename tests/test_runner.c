/* Tests of the scene runner build/ibm (examples/ibm.c): scene-file errors,
   a run and its mass balance, determinism, every output file read back, the
   command line. The runner is run as a program (popen/system), as a user
   would; it is found next to this test's binary (build/ibm, or
   build/sanitize/ibm under `make sanitize`). The key table is read from
   examples/runner/ini.h only to list the keys the docs must hold. */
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
#include <unistd.h>
#include <dirent.h>
#include <sys/stat.h>
#include <sys/wait.h>

#include "ibm.h"                     /* only for IBM_VERSION_STRING and the group numbers */
#include "examples/runner/ini.h"     /* rn_keys: the key table */
#include "examples/runner/fmt.h"     /* rn_g9, rn_u64: the output files' numbers */
#include "tests/crc32_ref.h"         /* crc32_ref: the PNG chunks' CRCs checked bit by bit */
#include "examples/runner/render.h"  /* rn_render: the tiles' culling against drawing every sphere */

static char g_ibm[1024];             /* the runner */
static char g_tmp[256];              /* a scratch directory for this test run */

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

static void spit(const char *path, const char *text)
{
    FILE *f = fopen(path, "w");
    assert_non_null(f);
    fputs(text, f);
    fclose(f);
}

/* Runs `build/ibm ARGS` and returns its exit code; stdout and stderr go to
   *out (malloc'd, may be NULL). */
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

static int exists(const char *path)
{
    struct stat s;
    return stat(path, &s) == 0;
}

static void tmp_path(char *buf, size_t n, const char *name)
{
    snprintf(buf, n, "%s/%s", g_tmp, name);
}

/* ---- scene-file errors: one test per class --------------------------------- */

static const char *const valid_scene =
    "[domain]\nlx = 32e-6\nly = 16e-6\nlz = 32e-6\n[grid]\nnx = 8\nny = 4\nnz = 8\nmode = bulk\n"
    "[inoculum]\nhet = 4\n[mechanics]\nenabled = false\n[run]\nstop_time = 3000\n[output]\npng_width = 64\n";

/* Writes `text` as a scene, runs it into a fresh DIR and checks: exit code 2,
   the message holds every string of `want` (NULL-terminated), DIR was not
   created. */
static void expect_error(const char *text, const char *extra_args, const char *const *want)
{
    char scene[512], dir[512], *out = NULL;
    int rc, k;
    static int count;
    tmp_path(scene, sizeof scene, "bad.ini");
    snprintf(dir, sizeof dir, "%s/out_bad_%d", g_tmp, count++);
    spit(scene, text);
    rc = run_ibm(&out, "run %s --out %s %s", scene, dir, extra_args ? extra_args : "");
    assert_non_null(out);
    if (rc != 2) fprintf(stderr, "runner said: %s\n", out);
    assert_int_equal(rc, 2);
    for (k = 0; want[k]; k++) {
        if (!strstr(out, want[k])) fprintf(stderr, "missing \"%s\" in: %s\n", want[k], out);
        assert_non_null(strstr(out, want[k]));
    }
    assert_false(exists(dir));           /* nothing written */
    free(out);
    /* check says the same and also exits 2 */
    rc = run_ibm(NULL, "check %s %s", scene, extra_args ? extra_args : "");
    assert_int_equal(rc, 2);
}

static void test_valid_scene_checks(void **state)
{
    char scene[512], *out = NULL;
    (void)state;
    tmp_path(scene, sizeof scene, "valid.ini");
    spit(scene, valid_scene);
    assert_int_equal(run_ibm(&out, "check %s", scene), 0);
    assert_non_null(strstr(out, "valid"));
    free(out);
}

/* `check` prints every key, and Eq. 7's groups of the sweep's corners match
   the paper: delta = 1.52e-2 and 3.05e-2, kappa = 0.35 and 1.40, beta =
   1.33e-2 (Table 1 and Figs 4-6). The paper rounds rho_X ("about 150"), so
   delta is compared to 1 %. */
static void check_groups(const char *scene, double delta, double kappa)
{
    char *out = NULL, *p;
    double d, k, b;
    int i;
    assert_int_equal(run_ibm(&out, "check %s", scene), 0);
    for (i = 0; i < RN_NKEYS; i++) {
        char pat[96];
        snprintf(pat, sizeof pat, "\n%s = ", rn_keys[i].name);
        assert_non_null(strstr(out, pat));
    }
    p = strstr(out, "delta = ");
    assert_non_null(p);
    assert_int_equal(sscanf(p, "delta = %lf, kappa = %lf, beta = %lf", &d, &k, &b), 3);
    assert_true(fabs(d - delta) <= 0.01 * delta);
    assert_true(fabs(k - kappa) <= 1e-3 * kappa);
    assert_true(fabs(b - 1.33e-2) <= 1e-3 * 1.33e-2);
    free(out);
}

static void test_check_prints_the_papers_groups(void **state)
{
    (void)state;
    check_groups("scenes/fig4_delta_low_kappa_low.ini", 1.52e-2, 0.35);
    check_groups("scenes/fig4_delta_high_kappa_low.ini", 3.05e-2, 0.35);
    check_groups("scenes/fig4_delta_low_kappa_high.ini", 1.52e-2, 1.40);
    check_groups("scenes/fig4_delta_high_kappa_high.ini", 3.05e-2, 1.40);
}

static void test_error_unknown_section(void **state)
{
    static const char *const want[] = { "bad.ini:2", "[domian]", "allowed", "[domain]", NULL };
    (void)state;
    expect_error("# typo\n[domian]\nlx = 1e-5\n", NULL, want);
}

static void test_error_unknown_key(void **state)
{
    static const char *const want[] = { "bad.ini:3", "\"lenx\"", "[domain]", "\"1e-5\"", "allowed keys: lx, ly, lz", NULL };
    (void)state;
    expect_error("[domain]\nlx = 1e-5\nlenx = 1e-5\n", NULL, want);
}

static void test_error_malformed_line(void **state)
{
    static const char *const want[] = { "bad.ini:2", "malformed", "key = value", NULL };
    (void)state;
    expect_error("[domain]\nlx 1e-5\n", NULL, want);
}

static void test_error_malformed_section(void **state)
{
    static const char *const want[] = { "bad.ini:1", "malformed section", NULL };
    (void)state;
    expect_error("[domain\nlx = 1e-5\n", NULL, want);
}

static void test_error_key_outside_section(void **state)
{
    static const char *const want[] = { "bad.ini:1", "\"lx\"", "before any [section]", NULL };
    (void)state;
    expect_error("lx = 1e-5\n[domain]\n", NULL, want);
}

static void test_error_value_not_a_number(void **state)
{
    static const char *const want[] = { "bad.ini:3", "[domain] ly", "\"4O e-6\"", "not a finite number", "(0, 0.01]", NULL };
    (void)state;
    expect_error("[domain]\nlx = 1e-4\nly = 4O e-6\nlz = 1e-4\n", NULL, want);
}

static void test_error_value_not_an_integer(void **state)
{
    static const char *const want[] = { "bad.ini:2", "[grid] nx", "\"30.5\"", "not an integer", "[1, 1024]", NULL };
    (void)state;
    expect_error("[grid]\nnx = 30.5\n", NULL, want);
}

static void test_error_out_of_range(void **state)
{
    static const char *const want[] = { "bad.ini:5", "[grid] diffusivity_ratio", "1.5", "out of range", "(0, 1]", NULL };
    (void)state;
    expect_error("[domain]\nlx = 1e-4\nly = 4e-5\n[grid]\ndiffusivity_ratio = 1.5\n", NULL, want);
}

static void test_error_bad_choice(void **state)
{
    static const char *const want[] = { "bad.ini:2", "[grid] mode", "\"steady\"", "solve|bulk", NULL };
    (void)state;
    expect_error("[grid]\nmode = steady\n", NULL, want);
}

static void test_error_bad_boolean(void **state)
{
    static const char *const want[] = { "bad.ini:2", "[mechanics] enabled", "\"maybe\"", "true|false", NULL };
    (void)state;
    expect_error("[mechanics]\nenabled = maybe\n", NULL, want);
}

static void test_error_missing_value(void **state)
{
    static const char *const want[] = { "bad.ini:2", "[domain] lx", "no value", NULL };
    (void)state;
    expect_error("[domain]\nlx =\n", NULL, want);
}

static void test_error_missing_required(void **state)
{
    static const char *const want[] = { "missing required key", "[domain] lz", "(0, 0.01]", NULL };
    (void)state;
    expect_error("[domain]\nlx = 1e-4\nly = 4e-5\n[run]\nstop_time = 1000\n", NULL, want);
}

static void test_error_duplicate_key(void **state)
{
    static const char *const want[] = { "bad.ini:4", "[domain] lx", "set twice", "line 2", NULL };
    (void)state;
    expect_error("[domain]\nlx = 1e-4\nly = 4e-5\nlx = 2e-4\n", NULL, want);
}

static void test_error_inconsistent_keys(void **state)
{
    /* 100 x 40 x 100 um on 30 x 30 x 30 voxels: not cubes */
    static const char *const want[] = { "bad.ini:6", "[grid] nx", "cubes", NULL };
    (void)state;
    expect_error("[domain]\nlx = 1e-4\nly = 4e-5\nlz = 1e-4\n[grid]\nnx = 30\nny = 30\nnz = 30\n", NULL, want);
}

static void test_error_key_of_other_kinetics(void **state)
{
    static const char *const want[] = { "bad.ini:6", "[solutes] bulk_O2", "nitrifier only", NULL };
    (void)state;
    expect_error("[domain]\nlx = 1e-4\nly = 4e-5\nlz = 1e-4\n[solutes]\nbulk_O2 = 2e-2\n", NULL, want);
}

static void test_error_bad_set_override(void **state)
{
    static const char *const want1[] = { "--set:", "[grid] nx", "\"-3\"", "out of range", NULL };
    static const char *const want2[] = { "--set:", "malformed", NULL };
    static const char *const want3[] = { "--set:", "unknown key \"nxx\"", NULL };
    (void)state;
    expect_error(valid_scene, "--set grid.nx=-3", want1);
    expect_error(valid_scene, "--set gridnx=3", want2);
    expect_error(valid_scene, "--set grid.nxx=3", want3);
}

static void test_error_missing_file(void **state)
{
    char *out = NULL, dir[512];
    (void)state;
    tmp_path(dir, sizeof dir, "out_missing");
    assert_int_equal(run_ibm(&out, "run %s/no_such.ini --out %s", g_tmp, dir), 2);
    assert_non_null(strstr(out, "no_such.ini"));
    assert_non_null(strstr(out, "cannot open"));
    assert_false(exists(dir));
    free(out);
}

static void test_error_command_line(void **state)
{
    char scene[512];
    static const struct { const char *args, *want; } cases[] = {
        { "frobnicate %s", "unknown command frobnicate; the commands are run, resume, check, render" },
        { "run %s --bogus", "unknown option --bogus" },
        { "run %s --replicates 0", "--replicates 0: allowed: integer in [1, 1000]" },
        { "run %s --jobs 0", "--jobs 0: allowed: integer in [1, 256]" },
        { "run %s --seed -1", "--seed -1: allowed: integer in [0, 4294967295]" },
        { "run %s --checkpoint-every x", "--checkpoint-every x: allowed: integer in [1, 100000000]" },
        { "run %s --out", "--out needs a value" },
        { "run %s %s", "unexpected argument" },
        { "run", "run needs a scene file" },
        { "check", "check needs a scene file" },
        { "render", "render needs the output directory of a run" },
        { "check %s --out X", "check does not take --out" },
        { "check %s --replicates 3", "check does not take --replicates" },
        { "render %s --seed 5", "render does not take --seed" },
        { "run %s --width 100", "run does not take --width" },
        { "run %s --jobs 2", "--jobs runs replicates at once: it needs --replicates N" },
        { "run %s --seed 4294967295 --replicates 2", "the last replicate's seed, 4294967296, is above the limit 4294967295" },
    };
    size_t k;
    (void)state;
    tmp_path(scene, sizeof scene, "valid.ini");
    spit(scene, valid_scene);
    for (k = 0; k < sizeof cases / sizeof cases[0]; k++) {
        char *out = NULL;
        assert_int_equal(run_ibm(&out, cases[k].args, scene, scene), 2);
        if (!strstr(out, cases[k].want)) fprintf(stderr, "missing \"%s\" in: %s\n", cases[k].want, out);
        assert_non_null(strstr(out, cases[k].want));
        free(out);
    }
    assert_int_equal(run_ibm(NULL, ""), 2);
    {
        /* COMMAND --help is the usage; a path or an override too long for the runner's buffers is refused, not cut */
        char *out = NULL, longarg[700];
        assert_int_equal(run_ibm(&out, "run --help"), 0);
        assert_non_null(strstr(out, "usage:"));
        free(out);
        memset(longarg, 'd', 401);
        longarg[401] = 0;
        assert_int_equal(run_ibm(&out, "run %s --out %s/%s", scene, g_tmp, longarg), 2);
        assert_non_null(strstr(out, "the path is longer than 400 characters"));
        free(out);
        memcpy(longarg, "run.dt=500", 10);
        memset(longarg + 10, ' ', 520);
        memcpy(longarg + 530, "x", 2);
        assert_int_equal(run_ibm(&out, "check %s --set '%s'", scene, longarg), 2);
        assert_non_null(strstr(out, "longer than 500 characters"));
        free(out);
    }
}

/* The rules that join keys, and the scene against the mechanics: one entry
   per class of docs/errors.md (the name is the class), each checked as above
   (exit 2, the message, nothing written, `check` refuses it too). */
typedef struct error_case { const char *name, *extra, *want[6]; } error_case;

static void test_error_rules(void **state)
{
    static const error_case cases[] = {
        { "voxels above the limit", "--set domain.lx=1e-2 --set domain.ly=1e-2 --set domain.lz=1e-2 --set grid.nx=1024 --set grid.ny=1024 --set grid.nz=1024",
          { "[grid] nx", "1073741824 voxels", "limit of 67108864", NULL } },
        { "death diameter at or above division", "--set groups.death_diameter=2e-6",
          { "--set:", "[groups] death_diameter", "must be below division_diameter = 1.36e-06 m", NULL } },
        { "eps_ratio between 0 and 1", "--set groups.eps_ratio=0.5", { "[groups] eps_ratio", "0.5 must be 0 (no excretion) or > 1", NULL } },
        { "removal diameter at or above the inoculum's", "--set groups.removal_diameter=2e-6",
          { "[groups] removal_diameter", "must be below the inoculum diameter 1e-06 m", NULL } },
        { "key of the other kinetics (table1 only)", "--set solutes.kinetics=nitrifier --set groups.mu_max=1e-4",
          { "[groups] mu_max", "applies to kinetics = table1 only", NULL } },
        { "AOB or NOB without the nitrifier kinetics", "--set inoculum.aob=2", { "[inoculum] aob", "AOB and NOB grow only with kinetics = nitrifier", NULL } },
        { "empty inoculum", "--set inoculum.het=0", { "[inoculum] het", "the inoculum is empty", NULL } },
        { "capacity below the inoculum", "--set run.capacity=2", { "[run] capacity", "2 is below the 4 inoculated cells", NULL } },
        { "inoculum cells larger than the box", "--set domain.lz=4e-6 --set grid.nz=1 --set inoculum.diameter=5e-6",
          { "[inoculum] diameter", "cells of 5e-06 m do not fit in the 3.2e-05 x 1.6e-05 x 4e-06 m box", NULL } },
        { "inoculum does not fit on the substratum", "--set inoculum.het=600",
          { "[inoculum] het", "600 cells of 1e-06 m do not fit side by side on the 3.2e-05 x 1.6e-05 m substratum", NULL } },
        { "inoculum row longer than the box", "--set inoculum.layout=center --set inoculum.het=40",
          { "[inoculum] layout", "40 cells of 1e-06 m exceed lx = 3.2e-05 m", NULL } },
        { "a run without an end", "--set run.stop_time=0 --set run.stop_volume_fraction=0", { "[run] stop_time", "the run has no end", NULL } },
        { "stop height above the box", "--set run.stop_height=1e-3",
          { "[run] stop_height", "stop_height = 0.001 m is above the box's height lz = 3.2e-05 m", NULL } },
        { "flow start height above the box", "--set mechanics.enabled=true --set flow.shear_rate=1 --set flow.start_height=1e-3",
          { "[flow] start_height", "start_height = 0.001 m is above the box's height lz = 3.2e-05 m", NULL } },
        /* 1e-3 1/s x 1000 s = 1: forward Euler's m (1 - b dt) reaches 0 */
        { "forward Euler losing all the mass in a step", "--set groups.decay=1e-3",
          { "[groups] decay", "forward Euler (integrator = euler) would make the mass negative", "dt < 1000 s", NULL } },
        { "a rule's error at the key set last", "--set groups.division_diameter=7e-7",
          { "--set:", "[groups] division_diameter:", "death_diameter = 8e-07 m must be below division_diameter = 7e-07 m", NULL } },
        { "open boundary without mechanics", "--set domain.boundary_x=open",
          { "[domain] boundary_x", "open needs [mechanics] enabled = true", NULL } },
        { "shear flow without mechanics", "--set flow.shear_rate=1", { "[flow] shear_rate", "1 1/s needs [mechanics] enabled = true", NULL } },
        { "flow duration without a shear rate", "--set flow.duration=100", { "[flow] duration", "100 s is set but shear_rate is 0", NULL } },
        { "descent relaxation with Verlet", "--set mechanics.enabled=true --set mechanics.integrator=verlet --set mechanics.relaxation=descent",
          { "[mechanics] relaxation", "descent needs integrator = overdamped", NULL } },
        { "Runge-Kutta-Chebyshev stages with FIRE", "--set mechanics.enabled=true --set mechanics.relaxation=fire --set mechanics.stages=3",
          { "[mechanics] stages", "3 needs integrator = overdamped and relaxation = dynamics", NULL } },
        { "check_every with Runge-Kutta-Chebyshev stages", "--set mechanics.enabled=true --set mechanics.stages=3 --set mechanics.check_every=5",
          { "[mechanics] check_every", "5 applies to Euler steps (stages = 1)", NULL } },
        { "implicit steps without mechanics_time", "--set mechanics.enabled=true --set flow.shear_rate=1 --set flow.implicit_dt=0.1",
          { "[flow] implicit_dt", "0.1 s is set but mechanics_time is 0", NULL } },
        { "implicit steps with Verlet", "--set mechanics.enabled=true --set mechanics.integrator=verlet --set flow.shear_rate=1 "
          "--set flow.mechanics_time=0.01 --set flow.implicit_dt=0.001",
          { "[flow] implicit_dt", "0.001 s needs [mechanics] integrator = overdamped", NULL } },
        /* the flow at the box's top, shear_rate 1 1/s x lz 32 um = 3.2e-5 m/s, carries an agent 0.00032 m in a step of 10 s */
        { "implicit step too long for the periodic box", "--set mechanics.enabled=true --set flow.shear_rate=1 "
          "--set flow.mechanics_time=10 --set flow.implicit_dt=10",
          { "[flow] implicit_dt", "0.00032 m in one step, more than a quarter of the periodic length lx = 3.2e-05 m", NULL } },
        { "explicit flow steps for more than 10 s", "--set mechanics.enabled=true --set flow.shear_rate=1 --set flow.mechanics_time=100",
          { "[flow] mechanics_time", "100 s of explicit steps", "at most 10 s, or set implicit_dt or capped_dt", NULL } },
        { "a held bed with Verlet", "--set mechanics.enabled=true --set mechanics.integrator=verlet --set flow.shear_rate=0.1 "
          "--set flow.mechanics_time=1e-4",
          { "anchor_height = 2e-06 m holds a bed of agents under the flow's mechanics_time", "set [flow] anchor_height = 0", NULL } },
        { "capped steps without mechanics_time", "--set mechanics.enabled=true --set flow.shear_rate=1 --set flow.capped_dt=10",
          { "[flow] capped_dt", "10 s needs mechanics_time > 0 (it is 0 s)", NULL } },
        { "quasi-static together with mechanics_time", "--set mechanics.enabled=true --set flow.shear_rate=1 --set flow.quasi_static=true --set flow.mechanics_time=0.01",
          { "[flow] quasi_static", "true together with mechanics_time = 0.01 s", NULL } },
        /* sqrt(m_eff / kn) with m_eff = 150 kg/m^3 pi/6 (1 um)^3 / 2 = 3.92699e-17 kg: 6.26657e-09 s for kn = 1 */
        { "DEM step above the contact stability limit", "--set mechanics.enabled=true --set mechanics.integrator=verlet --set mechanics.kn=1",
          { "[mechanics] kn", "dt = 1e-07 s is above the stability limit 6.26657e-09 s = sqrt(m_eff / kn)", NULL } },
        /* 1 / (2 sqrt(1e15)) = 1.58114e-08 s */
        { "DEM step above the EPS-bond stability limit", "--set mechanics.enabled=true --set mechanics.integrator=verlet --set mechanics.k_eps=1e15",
          { "[mechanics] k_eps", "above the stability limit 1.58114e-08 s = 1 / (2 sqrt(k_eps))", NULL } },
        /* the largest agent, r = 0.922368 um (below): m = 150 kg/m^3 x 4/3 pi r^3 = 4.93051e-16 kg, zeta = 6 pi 1e-11 x r
           = 1.73862e-16 kg/s, so m gamma_n / zeta = 2.83587 for gamma_n = 1 */
        { "overdamped dashpot gain at or above 1/2", "--set mechanics.enabled=true --set mechanics.gamma_n=1 --set flow.viscosity=1e-11",
          { "[mechanics] gamma_n", "needs m gamma_n / zeta < 0.5", "has 2.83587", NULL } },
        /* a cell: 2 x 2 x r_max + skin (the runner's 0.2 um), r_max = 0.5 x division_diameter 1.36 um x (1 + mu_max dt =
           1 + 1000/3600)^(1/3) x eps_ratio 1.25 (the defaults) = 0.922368 um: 3 cells 11.6684 um */
        { "periodic length shorter than 3 DEM cells", "--set mechanics.enabled=true --set domain.ly=8e-6 --set grid.ny=2",
          { "[domain] ly", "the periodic length ly = 8e-06 m is shorter than 3 cells", "1.16684e-05 m", NULL } },
    };
    size_t k;
    char *doc = slurp("docs/errors.md", NULL);
    (void)state;
    assert_non_null(doc);
    for (k = 0; k < sizeof cases / sizeof cases[0]; k++) {
        char row[200];
        fprintf(stderr, "  class: %s\n", cases[k].name);
        expect_error(valid_scene, cases[k].extra, cases[k].want);
        snprintf(row, sizeof row, "| %s |", cases[k].name);
        if (!strstr(doc, row)) fail_msg("docs/errors.md has no class \"%s\"", cases[k].name);
    }
    free(doc);
}

static void test_error_scene_syntax_more(void **state)
{
    static const char *const want_long[] = { "bad.ini:2", "line longer than 1022 characters", NULL };
    static const char *const want_nokey[] = { "bad.ini:2", "malformed line: no key before '='", NULL };
    static const char *const want_sec[] = { "--set:", "unknown section [grod]", NULL };
    char *text = (char *)malloc(1200);
    (void)state;
    snprintf(text, 1200, "[domain]\nlx = %01100d\n", 1);
    expect_error(text, NULL, want_long);
    free(text);
    expect_error("[domain]\n= 1e-5\n", NULL, want_nokey);
    expect_error(valid_scene, "--set grod.nx=3", want_sec);
    {
        static const char *const want_cr[] = { "bad.ini:1", "a carriage return inside the line", NULL };
        static const char *const want_nul[] = { "bad.ini:1", "a NUL byte in the line", NULL };
        char scene[512], *out = NULL;
        size_t k, n = strlen(valid_scene);
        char *cr = (char *)malloc(n + 1), *crlf = (char *)malloc(2 * n + 8);
        FILE *f;
        /* old Mac line ends (\r alone) are refused; \r\n and a UTF-8 byte order mark are read as the scene */
        for (k = 0; k <= n; k++) cr[k] = valid_scene[k] == '\n' ? '\r' : valid_scene[k];
        expect_error(cr, NULL, want_cr);
        free(cr);
        tmp_path(scene, sizeof scene, "nul.ini");
        f = fopen(scene, "wb");
        assert_non_null(f);
        fwrite("[domain]\0\n", 1, 10, f);
        fclose(f);
        assert_int_equal(run_ibm(&out, "check %s", scene), 2);
        assert_non_null(strstr(out, want_nul[1]));
        free(out);
        for (k = 0, n = 0; valid_scene[k]; k++) {
            if (valid_scene[k] == '\n') crlf[n++] = '\r';
            crlf[n++] = valid_scene[k];
        }
        crlf[n] = 0;
        tmp_path(scene, sizeof scene, "crlf.ini");
        spit(scene, crlf);
        free(crlf);
        assert_int_equal(run_ibm(NULL, "check %s", scene), 0);
        tmp_path(scene, sizeof scene, "bom.ini");
        f = fopen(scene, "wb");
        assert_non_null(f);
        fputs("\xEF\xBB\xBF", f);
        fputs(valid_scene, f);
        fclose(f);
        assert_int_equal(run_ibm(NULL, "check %s", scene), 0);
        /* a directory as the scene: it cannot be read */
        assert_int_equal(run_ibm(&out, "check %s", g_tmp), 2);
        assert_non_null(strstr(out, "cannot read the scene file: Is a directory"));
        free(out);
        /* an underflow reads as the tiny number it is (1e-310 is subnormal, not an error), -0 as 0 */
        tmp_path(scene, sizeof scene, "valid.ini");
        spit(scene, valid_scene);
        assert_int_equal(run_ibm(&out, "check %s --set groups.removal_diameter=1e-310", scene), 0);
        assert_non_null(strstr(out, "removal_diameter = 1e-310 "));
        free(out);
        assert_int_equal(run_ibm(&out, "check %s --set groups.removal_diameter=-0", scene), 0);
        assert_non_null(strstr(out, "removal_diameter = 0 "));
        free(out);
    }
}

/* An output directory that cannot be made: exit 2, and the file in its way is untouched. */
static void test_error_output_dir(void **state)
{
    char scene[512], file[512], *out = NULL, *before, *after;
    (void)state;
    tmp_path(scene, sizeof scene, "valid.ini");
    spit(scene, valid_scene);
    tmp_path(file, sizeof file, "a_file");
    spit(file, "not a directory\n");
    before = slurp(file, NULL);
    assert_int_equal(run_ibm(&out, "run %s --out %s/sub", scene, file), 2);
    assert_non_null(strstr(out, "cannot create or write the output directory"));
    assert_non_null(strstr(out, "a_file/sub"));
    assert_non_null(strstr(out, "Not a directory"));
    free(out);
    assert_int_equal(run_ibm(&out, "run %s --out %s/sub --replicates 2", scene, file), 2);
    assert_non_null(strstr(out, "cannot create or write the output directory"));
    free(out);
    after = slurp(file, NULL);
    assert_string_equal(before, after);
    free(before);
    free(after);
    {
        /* a failure below new directories removes them again; a file named png in DIR: exit 2 before any output */
        char dir[1000], parent[600], path[1100], name[301];
        memset(name, 'n', 300);
        name[300] = 0;
        tmp_path(parent, sizeof parent, "newA");
        snprintf(dir, sizeof dir, "%s/newB/%s/x", parent, name);
        assert_int_equal(run_ibm(&out, "run %s --out %s", scene, dir), 2);
        assert_non_null(strstr(out, "File name too long"));
        free(out);
        assert_false(exists(parent));
        tmp_path(dir, sizeof dir, "png_is_a_file");
        mkdir(dir, 0777);
        snprintf(path, sizeof path, "%s/png", dir);
        spit(path, "mine\n");
        assert_int_equal(run_ibm(&out, "run %s --out %s", scene, dir), 2);
        assert_non_null(strstr(out, "png): Not a directory"));
        free(out);
        snprintf(path, sizeof path, "%s/scene.resolved.ini", dir);
        assert_false(exists(path));
    }
}

/* ---- help, version, docs --------------------------------------------------- */

/* docs/errors.md against the tests: every row of its tables (class | trigger
   | message | exit | checked | test) names a test that exists in the named
   file, its checked part is in its message cell, and the file's source looks
   for that part (as a C string: '"' written \"). A row without a checked part
   (in backticks) is checked by its exit code only. Markdown's \| is |. */
static void md_unescape(char *s)
{
    char *o = s;
    for (; *s; s++) {
        if (s[0] == '\\' && s[1] == '|') s++;
        *o++ = *s;
    }
    *o = 0;
}

static void test_errors_doc(void **state)
{
    char *doc = slurp("docs/errors.md", NULL), *line, *save = NULL, *p0;
    int rows = 0, checked = 0, exit_only = 0, table_lines = 0;
    (void)state;
    assert_non_null(doc);
    /* an independent count of the class rows: the lines that start "| ", but
       the tables' headers and the exit-code table's three rows (0, 1, 2) */
    for (p0 = doc; p0 && *p0; p0 = strchr(p0, '\n') ? strchr(p0, '\n') + 1 : NULL)
        if (!strncmp(p0, "| ", 2) && strncmp(p0, "| class ", 8) && strncmp(p0, "| code ", 7)) table_lines++;
    table_lines -= 3;
    for (line = strtok_r(doc, "\n", &save); line; line = strtok_r(NULL, "\n", &save)) {
        char *cell[8], *p = line + 1, *frag, *end, *src, *colon, want_fn[200], esc[600];
        int n = 0;
        size_t k, e = 0;
        if (line[0] != '|') continue;
        /* split on the | that are not \| */
        cell[n++] = p;
        for (; *p && n < 8; p++)
            if (*p == '|' && p[-1] != '\\') { *p = 0; cell[n++] = p + 1; }
        if (n != 7) continue;                          /* the exit-code table has 3 columns */
        if (strstr(cell[0], "class") || strstr(cell[0], "---")) continue;
        for (k = 0; k < 6; k++) md_unescape(cell[k]);
        rows++;
        /* the test: "tests/FILE.c: name" */
        colon = strchr(cell[5], ':');
        if (!colon) fail_msg("errors.md: row \"%s\" names no test", cell[0]);
        *colon = 0;
        while (*cell[5] == ' ') cell[5]++;
        src = slurp(cell[5], NULL);
        if (!src) fail_msg("errors.md: row \"%s\": no file %s", cell[0], cell[5]);
        end = colon + 1;
        while (*end == ' ') end++;
        k = strcspn(end, " ");
        end[k] = 0;
        snprintf(want_fn, sizeof want_fn, "static void %s(void **state)", end);
        if (!strstr(src, want_fn)) fail_msg("errors.md: row \"%s\": %s has no %s", cell[0], cell[5], end);
        frag = strchr(cell[4], '`');
        if (frag) {
            char *close = strrchr(cell[4], '`');
            assert_true(close > frag);
            *close = 0;
            frag++;
            if (!strstr(cell[2], frag)) fail_msg("errors.md: row \"%s\": checked \"%s\" is not in its message", cell[0], frag);
            for (k = 0; frag[k] && e + 2 < sizeof esc; k++) {
                if (frag[k] == '"' || frag[k] == '\\') esc[e++] = '\\';
                esc[e++] = frag[k];
            }
            esc[e] = 0;
            if (!strstr(src, esc)) fail_msg("errors.md: row \"%s\": %s does not look for \"%s\"", cell[0], cell[5], esc);
            checked++;
        } else if (strstr(cell[4], "(exit code only)")) {
            exit_only++;
        } else {
            fail_msg("errors.md: row \"%s\" has neither a checked part in backticks nor \"(exit code only)\"", cell[0]);
        }
        free(src);
    }
    free(doc);
    /* every class row was read (a row with a cell too many or too few would be
       skipped by the split above), and each is checked by its message or says
       it is checked by the exit code only */
    assert_int_equal(rows, table_lines);
    assert_int_equal(checked + exit_only, rows);
}


static void test_help_lists_every_command(void **state)
{
    static const char *const cmds[] = { "ibm run", "ibm check", "ibm render", "ibm keys", "ibm --help", "ibm --version",
                                        "--out", "--set", "--seed", "--replicates", "--jobs", "--quiet", NULL };
    char *out = NULL;
    int k;
    (void)state;
    assert_int_equal(run_ibm(&out, "--help"), 0);
    for (k = 0; cmds[k]; k++) {
        if (!strstr(out, cmds[k])) fprintf(stderr, "--help does not mention %s\n", cmds[k]);
        assert_non_null(strstr(out, cmds[k]));
    }
    free(out);
    assert_int_equal(run_ibm(&out, "--version"), 0);
    assert_non_null(strstr(out, IBM_VERSION_STRING));
    free(out);
}

/* docs/scenes.md holds exactly what `ibm keys` prints from the key table, and
   names every key of the table. */
static void test_docs_match_key_table(void **state)
{
    char *doc = slurp("docs/scenes.md", NULL), *keys = NULL, *b, *e;
    int i;
    (void)state;
    assert_non_null(doc);
    assert_int_equal(run_ibm(&keys, "keys"), 0);
    b = strstr(doc, "<!-- keys:begin -->\n");
    e = strstr(doc, "<!-- keys:end -->");
    assert_non_null(b);
    assert_non_null(e);
    b += strlen("<!-- keys:begin -->\n");
    *e = '\0';
    if (strcmp(b, keys) != 0)
        fprintf(stderr, "docs/scenes.md is out of date: regenerate its key section with `build/ibm keys`\n");
    assert_string_equal(b, keys);
    for (i = 0; i < RN_NKEYS; i++) {
        char pat[96];
        snprintf(pat, sizeof pat, "| `%s` |", rn_keys[i].name);
        assert_non_null(strstr(b, pat));
    }
    free(doc);
    free(keys);
}

/* Every scene in scenes/ is valid. */
static void test_shipped_scenes_check(void **state)
{
    DIR *d = opendir("scenes");
    struct dirent *e;
    int n = 0;
    (void)state;
    assert_non_null(d);
    while ((e = readdir(d)) != NULL) {
        size_t len = strlen(e->d_name);
        char *out = NULL;
        int rc;
        if (len < 5 || strcmp(e->d_name + len - 4, ".ini")) continue;
        rc = run_ibm(&out, "check scenes/%s", e->d_name);
        if (rc != 0) fprintf(stderr, "scenes/%s: %s\n", e->d_name, out);
        assert_int_equal(rc, 0);
        free(out);
        n++;
    }
    closedir(d);
    assert_true(n >= 20);
}

/* ---- a run ------------------------------------------------------------------ */

typedef struct table { int rows, cols; char name[128][48]; double *v; } table;

static int col_of(const table *t, const char *name)
{
    int j;
    for (j = 0; j < t->cols; j++) if (!strcmp(t->name[j], name)) return j;
    return -1;
}

static double cell(const table *t, int row, const char *name)
{
    int j = col_of(t, name);
    assert_true(j >= 0);
    return t->v[(size_t)row * (size_t)t->cols + (size_t)j];
}

static void read_csv(const char *path, table *t)
{
    char *doc = slurp(path, NULL), *p, *line;
    int cap = 64;
    assert_non_null(doc);
    memset(t, 0, sizeof *t);
    line = strtok(doc, "\n");
    assert_non_null(line);
    for (p = line; ; ) {
        char *c = strchr(p, ',');
        if (c) *c = '\0';
        assert_true(t->cols < 128);
        snprintf(t->name[t->cols++], 48, "%s", p);
        if (!c) break;
        p = c + 1;
    }
    t->v = (double *)malloc(sizeof(double) * (size_t)cap * (size_t)t->cols);
    while ((line = strtok(NULL, "\n")) != NULL) {
        int j = 0;
        if (t->rows == cap) { cap *= 2; t->v = (double *)realloc(t->v, sizeof(double) * (size_t)cap * (size_t)t->cols); }
        for (p = line; j < t->cols; j++) {
            char *end;
            t->v[(size_t)t->rows * (size_t)t->cols + (size_t)j] = strtod(p, &end);
            assert_true(end != p);
            p = end;
            if (*p == ',') p++;
        }
        assert_true(*p == '\0');                 /* as many values as columns */
        t->rows++;
    }
    free(doc);
}

static double rel(double a, double b) { return fabs(a - b) / fabs(b); }

static void run_tiny(const char *name, const char *extra, char *dir, size_t n)
{
    char *out = NULL;
    int rc;
    tmp_path(dir, n, name);
    rc = run_ibm(&out, "run tests/scenes/tiny.ini --out %s --quiet %s", dir, extra ? extra : "");
    if (rc != 0) fprintf(stderr, "%s\n", out);
    assert_int_equal(rc, 0);
    free(out);
}

/* |change of the agents' mass since row 0 - (grown - lost + EPS made -
   removed - left)| at row r: the ledger's balance, 0 up to round-off */
static double ledger_gap(const table *t, int r, double m0)
{
    double lhs = cell(t, r, "total_mass") - m0;
    double rhs = cell(t, r, "grown") - cell(t, r, "lost") + cell(t, r, "eps_produced") - cell(t, r, "removed") - cell(t, r, "left");
    return fabs(lhs - rhs);
}

/* The ledger: over the run, the agents' mass changes by what grew, minus what
   was lost and removed, plus the EPS made, minus what left the box. The sums
   are of O(100) terms of similar size written with 17 digits, so 1e-12 of the
   total mass bounds their rounding. */
static void check_mass_balance(const char *name, const char *extra)
{
    char dir[512], path[600];
    table t;
    int r;
    double m0;
    run_tiny(name, extra, dir, sizeof dir);
    snprintf(path, sizeof path, "%s/stats.csv", dir);
    read_csv(path, &t);
    assert_int_equal(t.rows, 17);                 /* step 0 and 16 steps of 1000 s */
    m0 = cell(&t, 0, "total_mass");
    assert_true(m0 > 0);
    for (r = 0; r < t.rows; r++) {
        assert_int_equal((int)cell(&t, r, "step"), r);
        assert_true(fabs(cell(&t, r, "time") - 1000.0 * r) < 1e-6);
        assert_true(ledger_gap(&t, r, m0) <= 1e-12 * cell(&t, r, "total_mass"));
        /* the mass columns add up: cells of every group plus shells */
        assert_true(fabs(cell(&t, r, "biomass_HET") + cell(&t, r, "biomass_EPS") + cell(&t, r, "biomass_inert") +
                         cell(&t, r, "eps_shell_mass") - cell(&t, r, "total_mass")) <= 1e-12 * cell(&t, r, "total_mass"));
        assert_true(cell(&t, r, "agents") == cell(&t, r, "agents_HET") + cell(&t, r, "agents_EPS") + cell(&t, r, "agents_inert"));
        /* every relaxation reached the module's pressure tolerance, 1 Pa (tiny.ini sets neither it nor the step cap) */
        assert_true(fabs(cell(&t, r, "pressure")) < 1.0);
    }
    assert_true(cell(&t, t.rows - 1, "agents") > 4);       /* it grew and divided */
    assert_true(cell(&t, t.rows - 1, "divisions") > 0);
    assert_true(cell(&t, t.rows - 1, "relax_steps") > 0);  /* the mechanics ran */
    free(t.v);
}

/* [mechanics] check_every reaches the relaxation: it tests the pressure
   only every check_every steps, so every relaxation of tiny.ini (no step
   cap) ends after a multiple of them, 0 included (already relaxed); with
   the module's default, of 10 (Euler steps, the default stages = 1). */
static void test_check_every_key(void **state)
{
    static const struct { const char *extra; int every; } cases[] = {
        { "--set mechanics.check_every=7", 7 }, { NULL, 10 } };
    int c, r;
    (void)state;
    for (c = 0; c < 2; c++) {
        char dir[512], path[600];
        table t;
        double steps = 0;
        run_tiny(c ? "check_default" : "check_7", cases[c].extra, dir, sizeof dir);
        snprintf(path, sizeof path, "%s/stats.csv", dir);
        read_csv(path, &t);
        for (r = 0; r < t.rows; r++) {
            const int k = (int)cell(&t, r, "relax_steps");
            assert_int_equal(k % cases[c].every, 0);
            steps += k;
        }
        assert_true(steps > 0);   /* the mechanics ran */
        free(t.v);
    }
}

/* The default relaxation, the preconditioned descent, the list rebuilt at
   skin / 2, the step bound kept until the next list build, and
   Runge-Kutta-Chebyshev steps of 3 stages. */
static void test_run_mass_balance(void **state)
{
    (void)state;
    check_mass_balance("run_a", NULL);
    check_mass_balance("run_descent", "--set mechanics.relaxation=descent");
    check_mass_balance("run_nokeep", "--set mechanics.keep_list=false");
    check_mass_balance("run_listbound", "--set mechanics.adaptive_step=false");
    check_mass_balance("run_rkc", "--set mechanics.stages=3");
}

/* Quasi-static shear ([flow] quasi_static) on tiny.ini with an open x
   boundary, the flow from step 8. Central contacts and bonds and a
   frictionless substratum cannot hold anything against the drag, so without
   a held bed the whole colony is carried out at the flow's first step (the
   ledger's `left` takes all of its mass); with the 2 um bed (the 4 cells of
   the inoculum sit in it) it stays and keeps growing. The ledger balances
   at every step in both (tolerance as test_run_mass_balance). */
static void test_run_quasi_static(void **state)
{
    int bed;
    (void)state;
    for (bed = 0; bed < 2; bed++) {
        char dir[512], path[600];
        table t;
        int r;
        double m0;
        run_tiny(bed ? "qs_bed" : "qs_nobed",
                 bed ? "--set domain.boundary_x=open --set flow.shear_rate=1 --set flow.start_time=8000 --set flow.quasi_static=true"
                     : "--set domain.boundary_x=open --set flow.shear_rate=1 --set flow.start_time=8000 --set flow.quasi_static=true "
                       "--set flow.anchor_height=0",
                 dir, sizeof dir);
        snprintf(path, sizeof path, "%s/stats.csv", dir);
        read_csv(path, &t);
        assert_int_equal(t.rows, 17);
        m0 = cell(&t, 0, "total_mass");
        for (r = 0; r < t.rows; r++) {
            assert_true(ledger_gap(&t, r, m0) <= 1e-12 * (m0 + cell(&t, r, "grown")));
            if (r <= 8) assert_true(cell(&t, r, "left") == 0);   /* no flow yet */
        }
        if (!bed) {
            assert_true(cell(&t, 9, "agents") == 0);
            assert_true(rel(cell(&t, 9, "left"), cell(&t, 8, "total_mass") + (cell(&t, 9, "grown") - cell(&t, 8, "grown")) -
                            (cell(&t, 9, "lost") - cell(&t, 8, "lost")) + (cell(&t, 9, "eps_produced") - cell(&t, 8, "eps_produced"))) < 1e-12);
        } else {
            for (r = 9; r < t.rows; r++) assert_true(cell(&t, r, "agents") >= cell(&t, r - 1, "agents"));
            assert_true(cell(&t, t.rows - 1, "left") == 0);
        }
        free(t.v);
    }
}

/* Implicit steps ([flow] mechanics_time with implicit_dt) on tiny.ini with
   an open x boundary, the flow from step 8: 0.5 s of flow per step in two
   backward-Euler steps. The bed holds only the bottom layer (centres below
   0.6 um; the 2 um default would hold the whole small colony, which then has
   nothing to solve). The ledger balances at every step (tolerance as
   test_run_mass_balance) and the mechanics runs (FIRE iterations counted as
   relax_steps) at every step under flow. */
/* tiny.ini with an open x face and a flow of 1 1/s from t = 8000 s (step
   9 on) that runs mechanics_time per step, plus `extra`: the ledger holds at
   every row (nothing is lost but what leaves), and from row 9 each row's
   relaxation steps are `steps` (0: any number above 0). */
static void check_flow_run(const char *name, const char *extra, double steps)
{
    char dir[512], path[600], sets[1024];
    table t;
    int r;
    double m0;
    snprintf(sets, sizeof sets, "--set domain.boundary_x=open --set flow.shear_rate=1 --set flow.start_time=8000 %s", extra);
    run_tiny(name, sets, dir, sizeof dir);
    snprintf(path, sizeof path, "%s/stats.csv", dir);
    read_csv(path, &t);
    assert_int_equal(t.rows, 17);
    m0 = cell(&t, 0, "total_mass");
    for (r = 0; r < t.rows; r++) {
        assert_true(ledger_gap(&t, r, m0) <= 1e-12 * (m0 + cell(&t, r, "grown")));
        if (r >= 9 && steps > 0) assert_true(cell(&t, r, "relax_steps") == steps);
        if (r >= 9 && steps == 0) assert_true(cell(&t, r, "relax_steps") > 0);
    }
    assert_true(cell(&t, t.rows - 1, "agents") > 0);
    free(t.v);
}

static void test_run_implicit(void **state)
{
    (void)state;
    check_flow_run("implicit", "--set flow.mechanics_time=0.5 --set flow.implicit_dt=0.25 --set flow.anchor_height=0.6e-6", 0);
}

/* NUFEB's capped integration under the flow ([flow] capped_dt): from the
   flow's start each step runs mechanics_time / capped_dt = 1000 / 10 = 100
   mechanics steps (before it, the usual relaxation), and the ledger holds. */
static void test_run_capped(void **state)
{
    (void)state;
    check_flow_run("capped", "--set flow.mechanics_time=1000 --set flow.capped_dt=10", 100);
}

/* Rows a and b of two stats tables agree in every column but the wall times. */
static void assert_same_row(const table *t, int a, const table *u, int b)
{
    int j;
    assert_int_equal(t->cols, u->cols);
    for (j = 0; j < t->cols; j++) {
        double x = t->v[(size_t)a * (size_t)t->cols + (size_t)j], y = u->v[(size_t)b * (size_t)u->cols + (size_t)j];
        if (!strncmp(t->name[j], "wall_", 5)) continue;
        if (!(x == y || (x != x && y != y))) fprintf(stderr, "column %s: %.17g against %.17g\n", t->name[j], x, y);
        assert_true(x == y || (x != x && y != y));
    }
}

/* [run] stop_height, and the height series' pipeline of tools/reproduce.py
   (grow to a height, then shear from that checkpoint), against the run of
   the sheared scene from step 0, whose flow starts when the film reaches H
   (flow.start_height = H):
   - with stop_height = H the run ends after the first step whose max_height
     reaches H, with the rows of the reference up to there (the flow has
     just been switched on in that step's output, as in the reference);
   - a run from that checkpoint without stop_height gives the reference's
     rows after it. */
/* --from with the solver: the branch's first row is the state it starts
   from, so its solver columns are those of the source's last solve (its last
   row), not of a solve of the inoculum; and the branch's next rows are the
   unbroken run's (the same scene to a later stop, from step 0). */
static void test_fork_first_row_solver(void **state)
{
    char src[512], dst[512], whole[512], path[700];
    table a, b, c;
    int k, j, n;
    (void)state;
    run_tiny("fk_src", "--set grid.mode=solve --set run.stop_time=8000 --checkpoint-every 8", src, sizeof src);
    run_tiny("fk_whole", "--set grid.mode=solve --set run.stop_time=12000", whole, sizeof whole);
    tmp_path(dst, sizeof dst, "fk_dst");
    assert_int_equal(run_ibm(NULL, "run tests/scenes/tiny.ini --out %s --quiet --set grid.mode=solve --set run.stop_time=12000 --from %s",
                             dst, src), 0);
    snprintf(path, sizeof path, "%s/stats.csv", src); read_csv(path, &a);
    snprintf(path, sizeof path, "%s/stats.csv", dst); read_csv(path, &b);
    snprintf(path, sizeof path, "%s/stats.csv", whole); read_csv(path, &c);
    n = a.rows - 1;                                  /* the source's last row: step 8 */
    assert_true(cell(&a, n, "step") == 8 && cell(&b, 0, "step") == 8);
    assert_true(cell(&a, n, "sweeps_S") > 0);
    assert_true(cell(&b, 0, "sweeps_S") == cell(&a, n, "sweeps_S"));
    assert_true(cell(&b, 0, "residual_S") == cell(&a, n, "residual_S"));
    assert_true(cell(&b, 0, "flux_S") == cell(&a, n, "flux_S"));
    /* every column but the wall times, every row; the first row's relaxation
       columns are 0, as in row 0 of a fresh run (docs/scenes.md: --from) */
    for (k = 0; k < b.rows; k++)
        for (j = 0; j < b.cols; j++) {
            if (!strncmp(b.name[j], "wall_", 5)) continue;
            if (k == 0 && (!strcmp(b.name[j], "relax_steps") || !strcmp(b.name[j], "pressure"))) {
                assert_true(b.v[j] == 0);
                continue;
            }
            assert_true(b.v[k * b.cols + j] == cell(&c, 8 + k, b.name[j]));
        }
    free(a.v); free(b.v); free(c.v);
}

static void test_stop_height_and_fork_chain(void **state)
{
    char ref[512], stopped[512], branch[512], path[600], extra[1024];
    /* 1 um voxels: Eq. 8's h_max counts voxels, and tiny.ini's 4 um ones stay at one voxel in 16 steps */
    const char *flow = "--set grid.nx=32 --set grid.ny=16 --set grid.nz=32 --set domain.boundary_x=open --set flow.shear_rate=2 "
                       "--set mechanics.k_eps=0 --set flow.start_time=0";
    table t, u, v;
    double H;
    int k, kstop = -1;
    (void)state;
    /* H between the heights of rows 6 and 10 of an unsheared run: crossed mid-run */
    run_tiny("sh_probe", "--set grid.nx=32 --set grid.ny=16 --set grid.nz=32", ref, sizeof ref);
    snprintf(path, sizeof path, "%s/stats.csv", ref);
    read_csv(path, &t);
    H = 0.5 * (cell(&t, 6, "max_height") + cell(&t, 10, "max_height"));
    free(t.v);
    snprintf(extra, sizeof extra, "%s --set flow.start_height=%.17g", flow, H);
    run_tiny("sh_ref", extra, ref, sizeof ref);
    snprintf(path, sizeof path, "%s/stats.csv", ref);
    read_csv(path, &t);
    for (k = 1; k < t.rows && kstop < 0; k++) if (cell(&t, k, "max_height") >= H) kstop = k;
    assert_true(kstop > 1 && kstop < t.rows - 3);
    assert_true(cell(&t, kstop - 1, "shear_rate") == 0);
    assert_true(cell(&t, kstop, "shear_rate") == 2);
    snprintf(extra, sizeof extra, "%s --set flow.start_height=%.17g --set run.stop_height=%.17g --checkpoint-every 1000", flow, H, H);
    run_tiny("sh_stopped", extra, stopped, sizeof stopped);
    snprintf(path, sizeof path, "%s/stats.csv", stopped);
    read_csv(path, &u);
    assert_int_equal(u.rows, kstop + 1);
    for (k = 0; k < u.rows; k++) assert_same_row(&t, k, &u, k);
    snprintf(extra, sizeof extra, "%s --set flow.start_height=%.17g --from %s", flow, H, stopped);
    run_tiny("sh_branch", extra, branch, sizeof branch);
    snprintf(path, sizeof path, "%s/stats.csv", branch);
    read_csv(path, &v);
    assert_int_equal(v.rows, t.rows - kstop);
    assert_true(cell(&v, 0, "step") == kstop);
    for (k = 1; k < v.rows; k++) assert_same_row(&t, kstop + k, &v, k);
    free(t.v); free(u.v); free(v.v);
}

/* A small floc without a substratum (tiny.ini: 8 HET cells of 1 um in a
   2 x 2 x 2 cluster at the box's centre, the bulk on all six faces), grown
   8 steps and then sheared about its centre without EPS adhesion so that it
   breaks up. Checked against expectations that do not come from the code:
   - flocs.csv and the floc columns of stats.csv are there, named as documented;
   - step 0, the inoculum: one floc of the 8 touching cells holding all the
     biomass; its equivalent diameter is that of 8 unit spheres, 2 um; its
     radius of gyration that of 8 spheres of radius r = 0.5 um with centres
     at (+-0.5, +-0.5, +-0.5) um: R_g^2 = 3 x 0.5^2 + 3/5 r^2 = 0.9 um^2;
   - the ledger holds at every step (as test_run_mass_balance): no wall, no
     open face, nothing leaves;
   - the largest floc never holds more agents or biomass than the run;
   - the cumulative floc_splits and floc_merges of each row of stats.csv are
     the numbers of split and merge rows of flocs.csv up to that step, and
     every event row lists as many parts (>= 2) as it says;
   - the shear breaks the floc: more flocs and splits at the end than before it. */
static void test_floc_scene(void **state)
{
    static const char *const cols[] = { "flocs", "floc_agents", "floc_biomass", "floc_eq_diameter", "floc_radius_gyration",
                                        "floc_fractal_dimension", "floc_fit_rmin", "floc_fit_rmax", "floc_splits", "floc_merges" };
    char dir[512], path[600], *doc, *line, *save = NULL;
    table t;
    int r, k, rows = 0, flow_row = -1;
    long splits_upto[64], merges_upto[64];
    double m0;
    (void)state;
    run_tiny("floc", "--set domain.substratum=false --set inoculum.layout=cluster --set inoculum.het=8 "
             "--set grid.mode=solve --set grid.supply=all --set run.stop_time=16000 --set flow.shear_rate=50 "
             "--set flow.start_time=8000 --set flow.rest_height=16e-6 --set flow.advection=false "
             "--set flow.mechanics_time=0.02 --set mechanics.k_eps=0", dir, sizeof dir);
    snprintf(path, sizeof path, "%s/stats.csv", dir);
    read_csv(path, &t);
    assert_int_equal(t.rows, 17);
    for (k = 0; k < (int)(sizeof cols / sizeof cols[0]); k++) assert_true(col_of(&t, cols[k]) >= 0);
    assert_int_equal((int)cell(&t, 0, "flocs"), 1);
    assert_int_equal((int)cell(&t, 0, "floc_agents"), 8);
    assert_true(rel(cell(&t, 0, "floc_biomass"), cell(&t, 0, "total_mass")) < 1e-12);
    assert_true(rel(cell(&t, 0, "floc_eq_diameter"), 2e-6) < 1e-8);          /* 9 digits written */
    assert_true(rel(cell(&t, 0, "floc_radius_gyration"), sqrt(0.9) * 1e-6) < 1e-8);
    m0 = cell(&t, 0, "total_mass");
    for (r = 0; r < t.rows; r++) {
        assert_true(ledger_gap(&t, r, m0) <= 1e-12 * cell(&t, r, "total_mass"));
        assert_true(cell(&t, r, "left") == 0);
        assert_true(cell(&t, r, "floc_agents") <= cell(&t, r, "agents"));
        assert_true(cell(&t, r, "floc_biomass") <= cell(&t, r, "total_mass") * (1 + 1e-12));
        if (flow_row < 0 && cell(&t, r, "shear_rate") > 0) flow_row = r;
    }
    assert_true(flow_row > 0 && flow_row < t.rows - 2);
    /* flocs.csv: its header, its rows counted per step */
    snprintf(path, sizeof path, "%s/flocs.csv", dir);
    doc = slurp(path, NULL);
    assert_non_null(doc);
    line = strtok_r(doc, "\n", &save);
    assert_non_null(line);
    assert_string_equal(line, "time,step,kind,agents,biomass,parts,part_agents,part_biomass");
    for (r = 0; r < 64; r++) splits_upto[r] = merges_upto[r] = 0;
    while ((line = strtok_r(NULL, "\n", &save)) != NULL) {
        char kind[16], agents[4096], masses[4096];
        double time, biomass;
        int step, n, parts, na = 1, nm = 1;
        const char *c;
        assert_true(strlen(line) < 4000);
        n = sscanf(line, "%lf,%d,%15[a-z],%d,%lf,%d,%4095[0-9;],%4095[-+0-9.e;]", &time, &step, kind, &r, &biomass, &parts, agents, masses);
        assert_int_equal(n, 8);
        assert_true(step >= 1 && step < t.rows && fabs(time - 1000.0 * step) < 1e-6);
        assert_true(r >= 1 && biomass > 0 && parts >= 2);
        for (c = agents; *c; c++) na += *c == ';';
        for (c = masses; *c; c++) nm += *c == ';';
        assert_int_equal(na, parts);
        assert_int_equal(nm, parts);
        assert_true(!strcmp(kind, "split") || !strcmp(kind, "merge"));
        for (k = step; k < 64; k++) { if (kind[0] == 's') splits_upto[k]++; else merges_upto[k]++; }
        rows++;
    }
    for (r = 0; r < t.rows; r++) {
        assert_int_equal((long)cell(&t, r, "floc_splits"), splits_upto[r]);
        assert_int_equal((long)cell(&t, r, "floc_merges"), merges_upto[r]);
    }
    assert_true(rows > 0);
    assert_true(cell(&t, t.rows - 1, "flocs") > cell(&t, flow_row - 1, "flocs"));
    assert_true(cell(&t, t.rows - 1, "floc_splits") > cell(&t, flow_row - 1, "floc_splits"));
    free(doc);
    free(t.v);
}

/* Two runs with one seed give the same files, byte for byte, except the
   wall-time columns of stats.csv; another seed gives other agents. */
static void strip_wall(char *csv)
{
    /* cut every line at the first wall_ column (they are the last four) */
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

static void test_same_seed_same_files(void **state)
{
    char a[512], b[512], c[512], pa[1024], pb[1024];
    DIR *d;
    struct dirent *e;
    int files = 0;
    (void)state;
    /* with every phase: biology, the solver, mechanics, output */
    run_tiny("det_a", "--set grid.mode=solve", a, sizeof a);
    run_tiny("det_b", "--set grid.mode=solve", b, sizeof b);
    run_tiny("det_c", "--set grid.mode=solve --seed 8", c, sizeof c);
    d = opendir(a);
    assert_non_null(d);
    while ((e = readdir(d)) != NULL) {
        char *fa, *fb;
        size_t la, lb;
        if (e->d_name[0] == '.' || !strcmp(e->d_name, "png")) continue;
        snprintf(pa, sizeof pa, "%s/%s", a, e->d_name);
        snprintf(pb, sizeof pb, "%s/%s", b, e->d_name);
        fa = slurp(pa, &la);
        fb = slurp(pb, &lb);
        assert_non_null(fa);
        assert_non_null(fb);
        if (!strcmp(e->d_name, "stats.csv")) { strip_wall(fa); strip_wall(fb); la = strlen(fa); lb = strlen(fb); }
        if (la != lb || memcmp(fa, fb, la)) fprintf(stderr, "%s differs between two runs with one seed\n", e->d_name);
        assert_true(la == lb && memcmp(fa, fb, la) == 0);
        free(fa);
        free(fb);
        files++;
    }
    closedir(d);
    assert_true(files >= 8);
    {   /* the renders too */
        char *fa, *fb;
        size_t la, lb;
        snprintf(pa, sizeof pa, "%s/png/side_000016.png", a);
        snprintf(pb, sizeof pb, "%s/png/side_000016.png", b);
        fa = slurp(pa, &la);
        fb = slurp(pb, &lb);
        assert_non_null(fa);
        assert_non_null(fb);
        assert_true(la == lb && memcmp(fa, fb, la) == 0);
        free(fa);
        free(fb);
    }
    {   /* a different seed: different division draws, so different positions */
        char *fa, *fc;
        snprintf(pa, sizeof pa, "%s/agents_000016.vtp", a);
        snprintf(pb, sizeof pb, "%s/agents_000016.vtp", c);
        fa = slurp(pa, NULL);
        fc = slurp(pb, NULL);
        assert_non_null(fa);
        assert_non_null(fc);
        assert_true(strcmp(fa, fc) != 0);
        free(fa);
        free(fc);
    }
}

/* ---- the outputs read back ---------------------------------------------------- */

/* The numbers of <DataArray ... Name="name" ...> (or the Points array). */
static double *xml_array(const char *doc, const char *name, size_t n)
{
    const char *p;
    double *v = (double *)malloc(sizeof(double) * (n ? n : 1));
    size_t i;
    char pat[96];
    if (name) { snprintf(pat, sizeof pat, "Name=\"%s\"", name); p = strstr(doc, pat); }
    else { p = strstr(doc, "<Points>"); if (p) p = strstr(p, "<DataArray"); }
    assert_non_null(p);
    p = strchr(p, '>');
    assert_non_null(p);
    p++;
    for (i = 0; i < n; i++) {
        char *end;
        v[i] = strtod(p, &end);
        assert_true(end != p);
        p = end;
    }
    while (*p == ' ' || *p == '\n') p++;
    assert_true(!strncmp(p, "</DataArray>", 12));   /* exactly n values */
    return v;
}

static size_t xml_count(const char *doc, const char *attr)
{
    const char *p = strstr(doc, attr);
    assert_non_null(p);
    return (size_t)strtoull(p + strlen(attr), NULL, 10);
}

/* Well-formed enough: every <Tag ...> has its </Tag> or is self-closing, in order. */
static void xml_balanced(const char *doc)
{
    char stack[32][32];
    int depth = 0;
    const char *p = doc;
    while ((p = strchr(p, '<')) != NULL) {
        const char *e = strchr(p, '>');
        assert_non_null(e);
        if (p[1] == '?') { p = e; continue; }
        if (p[1] == '/') {
            size_t n = strcspn(p + 2, " >");
            assert_true(depth > 0);
            depth--;
            assert_true(strlen(stack[depth]) == n && !strncmp(stack[depth], p + 2, n));
        } else if (e[-1] != '/') {
            size_t n = strcspn(p + 1, " >");
            assert_true(depth < 32 && n < 32);
            memcpy(stack[depth], p + 1, n);
            stack[depth][n] = '\0';
            depth++;
        }
        p = e;
    }
    assert_int_equal(depth, 0);
}

/* The last frame of the LAMMPS dump: id type x y z radius rows. */
static size_t dump_last_frame(const char *path, double **rows)
{
    char *doc = slurp(path, NULL), *p, *last = NULL;
    size_t n, i;
    assert_non_null(doc);
    for (p = doc; (p = strstr(p, "ITEM: TIMESTEP")) != NULL; p++) last = p;
    assert_non_null(last);
    p = strstr(last, "ITEM: NUMBER OF ATOMS\n");
    assert_non_null(p);
    n = (size_t)strtoull(p + 22, NULL, 10);
    p = strstr(p, "ITEM: ATOMS id type x y z radius\n");
    assert_non_null(p);
    p += strlen("ITEM: ATOMS id type x y z radius\n");
    *rows = (double *)malloc(sizeof(double) * 6 * (n ? n : 1));
    for (i = 0; i < 6 * n; i++) {
        char *end;
        (*rows)[i] = strtod(p, &end);
        assert_true(end != p);
        p = end;
    }
    while (*p == '\n') p++;
    assert_true(*p == '\0');
    free(doc);
    return n;
}

static void test_vtk_and_dump_read_back(void **state)
{
    char dir[512], path[700], *doc;
    table t;
    size_t n, i, nd;
    double *rad, *grp, *id, *bio, *eps, *pts, *dump, sum[5] = { 0 }, eps_sum = 0;
    int g;
    (void)state;
    run_tiny("vtk", NULL, dir, sizeof dir);
    snprintf(path, sizeof path, "%s/stats.csv", dir);
    read_csv(path, &t);

    /* the agents of the last step against stats.csv and against the dump */
    snprintf(path, sizeof path, "%s/agents_000016.vtp", dir);
    doc = slurp(path, NULL);
    assert_non_null(doc);
    xml_balanced(doc);
    assert_non_null(strstr(doc, "<VTKFile type=\"PolyData\""));
    n = xml_count(doc, "NumberOfPoints=\"");
    assert_int_equal(n, (size_t)cell(&t, 16, "agents"));
    assert_int_equal(xml_count(doc, "NumberOfVerts=\""), n);
    rad = xml_array(doc, "radius", n);
    grp = xml_array(doc, "group", n);
    id = xml_array(doc, "id", n);
    bio = xml_array(doc, "biomass", n);
    eps = xml_array(doc, "eps_mass", n);
    pts = xml_array(doc, NULL, 3 * n);
    free(xml_array(doc, "connectivity", n));
    free(xml_array(doc, "offsets", n));
    free(doc);
    for (i = 0; i < n; i++) {
        assert_true(grp[i] >= 0 && grp[i] < 5);
        sum[(int)grp[i]] += bio[i];
        eps_sum += eps[i];
        assert_true(rad[i] > 0 && rad[i] < 1e-6);
        assert_true(pts[3 * i + 2] > -1e-6);
    }
    /* 9 significant digits in the file: 1e-8 relative */
    assert_true(fabs(sum[IBM_HET] - cell(&t, 16, "biomass_HET")) <= 1e-8 * cell(&t, 16, "biomass_HET"));
    assert_true(fabs(sum[IBM_EPS] - cell(&t, 16, "biomass_EPS")) <= 1e-8 * cell(&t, 16, "biomass_EPS") + 1e-30);
    assert_true(fabs(eps_sum - cell(&t, 16, "eps_shell_mass")) <= 1e-8 * cell(&t, 16, "eps_shell_mass") + 1e-30);

    snprintf(path, sizeof path, "%s/agents.lammpstrj", dir);
    nd = dump_last_frame(path, &dump);
    assert_int_equal(nd, n);
    for (i = 0; i < n; i++) {
        assert_true(dump[6 * i] == id[i]);
        assert_true(dump[6 * i + 1] == grp[i] + 1);
        assert_true(dump[6 * i + 2] == pts[3 * i] && dump[6 * i + 3] == pts[3 * i + 1] && dump[6 * i + 4] == pts[3 * i + 2]);
        assert_true(dump[6 * i + 5] == rad[i]);
    }
    free(dump);
    free(rad); free(grp); free(id); free(bio); free(eps); free(pts);

    /* the fields: the density of each group times the voxel volume adds up
       to its biomass (centres outside the voxels in z do not count; none here) */
    snprintf(path, sizeof path, "%s/fields_000016.vti", dir);
    doc = slurp(path, NULL);
    assert_non_null(doc);
    xml_balanced(doc);
    assert_non_null(strstr(doc, "WholeExtent=\"0 8 0 4 0 8\""));
    assert_non_null(strstr(doc, "Spacing=\"4e-06 4e-06 4e-06\""));
    for (g = 0; g < 5; g++) {
        static const char *const names[5] = { "density_HET", "density_AOB", "density_NOB", "density_EPS", "density_inert" };
        static const char *const cols[5] = { "biomass_HET", "biomass_AOB", "biomass_NOB", "biomass_EPS", "biomass_inert" };
        double *f = xml_array(doc, names[g], 256), s = 0, want = cell(&t, 16, cols[g]);
        for (i = 0; i < 256; i++) s += f[i] * 64e-18;
        if (g == IBM_EPS) want += cell(&t, 16, "eps_shell_mass");   /* shells count with EPS */
        assert_true(fabs(s - want) <= 1e-8 * want + 1e-30);
        free(f);
    }
    free(doc);

    /* the collection: every snapshot in time order, every file there */
    snprintf(path, sizeof path, "%s/run.pvd", dir);
    doc = slurp(path, NULL);
    assert_non_null(doc);
    xml_balanced(doc);
    {
        const char *p = doc;
        double last = -1;
        int k = 0;
        static const int steps[] = { 0, 5, 10, 15, 16 };
        while ((p = strstr(p, "<DataSet ")) != NULL) {
            double ts = strtod(strstr(p, "timestep=\"") + 10, NULL);
            const char *f = strstr(p, "file=\"") + 6;
            char name[128], want[64];
            size_t len = strcspn(f, "\"");
            int part = atoi(strstr(p, "part=\"") + 6);
            memcpy(name, f, len);
            name[len] = '\0';
            assert_true(ts >= last);
            last = ts;
            snprintf(want, sizeof want, part == 0 ? "agents_%06d.vtp" : "fields_%06d.vti", steps[k / 2]);
            assert_string_equal(name, want);
            assert_true(fabs(ts - 1000.0 * steps[k / 2]) < 1e-6);
            snprintf(path, sizeof path, "%s/%s", dir, name);
            assert_true(exists(path));
            k++;
            p++;
        }
        assert_int_equal(k, 10);
    }
    free(doc);

    /* detachment.csv: a header (no detachment without flow) */
    snprintf(path, sizeof path, "%s/detachment.csv", dir);
    doc = slurp(path, NULL);
    assert_non_null(doc);
    assert_string_equal(doc, "time,step,agents,volume,biomass,id,last_link\n");
    free(doc);
    free(t.v);
}

/* ---- PNG: chunks, CRCs, an inflate (stored and fixed-Huffman blocks) ------- */

static uint32_t be32(const unsigned char *p) { return (uint32_t)p[0] << 24 | (uint32_t)p[1] << 16 | (uint32_t)p[2] << 8 | p[3]; }

typedef struct bitin { const unsigned char *p; size_t n, pos; uint32_t bit; } bitin;

static unsigned getbits(bitin *b, int n)
{
    unsigned v = 0;
    int i;
    for (i = 0; i < n; i++) {
        assert_true(b->pos < b->n);
        v |= (unsigned)((b->p[b->pos] >> b->bit) & 1u) << i;
        if (++b->bit == 8) { b->bit = 0; b->pos++; }
    }
    return v;
}

/* One symbol of the fixed literal/length code (RFC 1951, 3.2.6). */
static unsigned fixed_lit(bitin *b)
{
    unsigned code = 0;
    int len;
    for (len = 1; len <= 9; len++) {
        code = code << 1 | getbits(b, 1);
        if (len == 7 && code <= 0x17) return 256 + code;
        if (len == 8 && code >= 0x30 && code <= 0xBF) return code - 0x30;
        if (len == 8 && code >= 0xC0 && code <= 0xC7) return 280 + code - 0xC0;
        if (len == 9 && code >= 0x190) return 144 + code - 0x190;
    }
    fail_msg("bad fixed Huffman code");
    return 0;
}

static size_t inflate_zlib(const unsigned char *z, size_t zn, unsigned char *out, size_t cap)
{
    static const unsigned short lbase[29] = { 3, 4, 5, 6, 7, 8, 9, 10, 11, 13, 15, 17, 19, 23, 27, 31, 35, 43, 51, 59, 67, 83, 99, 115, 131, 163, 195, 227, 258 };
    static const unsigned char lext[29] = { 0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 2, 3, 3, 3, 3, 4, 4, 4, 4, 5, 5, 5, 5, 0 };
    static const unsigned short dbase[30] = { 1, 2, 3, 4, 5, 7, 9, 13, 17, 25, 33, 49, 65, 97, 129, 193, 257, 385, 513, 769, 1025, 1537, 2049, 3073, 4097, 6145, 8193, 12289, 16385, 24577 };
    static const unsigned char dext[30] = { 0, 0, 0, 0, 1, 1, 2, 2, 3, 3, 4, 4, 5, 5, 6, 6, 7, 7, 8, 8, 9, 9, 10, 10, 11, 11, 12, 12, 13, 13 };
    bitin b;
    size_t o = 0;
    unsigned final;
    uint32_t a = 1, s2 = 0;
    size_t i;
    assert_true(zn >= 6);
    assert_int_equal(z[0] & 0x0F, 8);                    /* deflate */
    assert_int_equal(((unsigned)z[0] << 8 | z[1]) % 31, 0);
    b.p = z + 2; b.n = zn - 6; b.pos = 0; b.bit = 0;
    do {
        unsigned type;
        final = getbits(&b, 1);
        type = getbits(&b, 2);
        if (type == 0) {
            unsigned len, nlen;
            if (b.bit) { b.bit = 0; b.pos++; }
            assert_true(b.pos + 4 <= b.n);
            len = b.p[b.pos] | (unsigned)b.p[b.pos + 1] << 8;
            nlen = b.p[b.pos + 2] | (unsigned)b.p[b.pos + 3] << 8;
            assert_int_equal(len, (~nlen) & 0xFFFF);
            b.pos += 4;
            assert_true(b.pos + len <= b.n && o + len <= cap);
            memcpy(out + o, b.p + b.pos, len);
            o += len;
            b.pos += len;
        } else {
            assert_int_equal(type, 1);                   /* the encoder writes fixed blocks only */
            for (;;) {
                unsigned sym = fixed_lit(&b);
                if (sym < 256) { assert_true(o < cap); out[o++] = (unsigned char)sym; }
                else if (sym == 256) break;
                else {
                    unsigned li = sym - 257, len, ds, dist;
                    assert_true(li < 29);
                    len = lbase[li] + getbits(&b, lext[li]);
                    ds = 0;
                    { int k; for (k = 0; k < 5; k++) ds = ds << 1 | getbits(&b, 1); }
                    assert_true(ds < 30);
                    dist = dbase[ds] + getbits(&b, dext[ds]);
                    assert_true(dist <= o && o + len <= cap);
                    while (len--) { out[o] = out[o - dist]; o++; }
                }
            }
        }
    } while (!final);
    for (i = 0; i < o; i++) { a = (a + out[i]) % 65521u; s2 = (s2 + a) % 65521u; }
    assert_int_equal(be32(z + zn - 4), s2 << 16 | a);    /* Adler-32 */
    return o;
}

/* Decodes an 8-bit RGB PNG into *rgb; checks signature, every CRC, IEND. */
static void png_decode(const char *path, int *w, int *h, unsigned char **rgb)
{
    size_t n, pos = 8, zn = 0, rawn, y, x, stride;
    unsigned char *f = (unsigned char *)slurp(path, &n), *z = NULL, *raw;
    int seen_end = 0;
    assert_non_null(f);
    assert_true(n > 8 && !memcmp(f, "\x89PNG\r\n\x1a\n", 8));
    z = (unsigned char *)malloc(n);
    while (pos + 12 <= n) {
        uint32_t len = be32(f + pos);
        const unsigned char *type = f + pos + 4;
        assert_true(pos + 12 + len <= n);
        assert_int_equal(crc32_ref(type, 4 + len), be32(f + pos + 8 + len));
        if (!memcmp(type, "IHDR", 4)) {
            *w = (int)be32(type + 4);
            *h = (int)be32(type + 8);
            assert_int_equal(type[12], 8);   /* bit depth */
            assert_int_equal(type[13], 2);   /* RGB */
        } else if (!memcmp(type, "IDAT", 4)) {
            memcpy(z + zn, type + 4, len);
            zn += len;
        } else if (!memcmp(type, "IEND", 4)) seen_end = 1;
        pos += 12 + len;
    }
    assert_true(seen_end && pos == n);
    stride = (size_t)*w * 3;
    rawn = (size_t)*h * (stride + 1);
    raw = (unsigned char *)malloc(rawn);
    assert_int_equal(inflate_zlib(z, zn, raw, rawn), rawn);
    *rgb = (unsigned char *)malloc(stride * (size_t)*h);
    for (y = 0; y < (size_t)*h; y++) {
        unsigned char ft = raw[y * (stride + 1)];
        const unsigned char *src = raw + y * (stride + 1) + 1;
        unsigned char *row = *rgb + y * stride, *up = y ? row - stride : NULL;
        assert_true(ft <= 4);
        for (x = 0; x < stride; x++) {
            int av = x >= 3 ? row[x - 3] : 0, bv = up ? up[x] : 0, cv = (x >= 3 && up) ? up[x - 3] : 0, pred = 0;
            if (ft == 1) pred = av;
            else if (ft == 2) pred = bv;
            else if (ft == 3) pred = (av + bv) / 2;
            else if (ft == 4) {
                int p = av + bv - cv, pa = abs(p - av), pb = abs(p - bv), pc = abs(p - cv);
                pred = (pa <= pb && pa <= pc) ? av : pb <= pc ? bv : cv;
            }
            row[x] = (unsigned char)(src[x] + pred);
        }
    }
    free(raw);
    free(z);
    free(f);
}

/* Pixels of the paper's HET blue: blue well above red and green. */
static size_t blue_pixels(const unsigned char *rgb, int w, int h)
{
    size_t i, n = 0;
    for (i = 0; i < (size_t)w * (size_t)h; i++) {
        const unsigned char *p = rgb + 3 * i;
        if (p[2] > 90 && p[2] > p[0] + 50 && p[2] > p[1] + 30) n++;
    }
    return n;
}

static void test_png_decodes(void **state)
{
    char dir[512], path[700];
    int w, h;
    unsigned char *rgb;
    (void)state;
    run_tiny("png", NULL, dir, sizeof dir);
    snprintf(path, sizeof path, "%s/png/side_000016.png", dir);
    png_decode(path, &w, &h, &rgb);
    assert_int_equal(w, 160);
    /* the side view's height (render.h): a 13-pixel header band, the box's
       height cropped to k lz/8 (k = 2..8) at 160 px / 32 um = 5 px/um, that
       is 20 k pixels, and the 6-pixel substratum band: 19 + 20 k */
    assert_true((h - 19) % 20 == 0 && h >= 19 + 40 && h <= 19 + 160);
    /* the HET cells are drawn in blue: the nearest cell is never hidden, and a
       cell at step 16 is at least a new daughter, 1.36 um / 2^(1/3) = 1.08 um
       across, a disk of pi (2.7 px)^2 = 23 px at 5 px/um */
    assert_true(blue_pixels(rgb, w, h) > 20);
    assert_int_equal(rgb[0], 255);                          /* the header band is white */
    free(rgb);
    snprintf(path, sizeof path, "%s/png/top_000016.png", dir);
    png_decode(path, &w, &h, &rgb);
    assert_int_equal(w, 160);
    assert_true(blue_pixels(rgb, w, h) > 20);
    free(rgb);
    snprintf(path, sizeof path, "%s/png/side_000000.png", dir);
    png_decode(path, &w, &h, &rgb);
    free(rgb);

    /* `ibm render DIR` draws the frames again from the .vtp files */
    assert_int_equal(run_ibm(NULL, "render %s --quiet --width 96", dir), 0);
    snprintf(path, sizeof path, "%s/png/top_000010.png", dir);
    png_decode(path, &w, &h, &rgb);
    assert_int_equal(w, 96);
    free(rgb);
    {
        char *out = NULL;
        assert_int_equal(run_ibm(&out, "render %s/no_such_dir", g_tmp), 2);
        assert_non_null(strstr(out, "is not the output directory of a run"));
        free(out);
    }
}

/* `ibm render` of a .vtp that does not parse, or whose values cannot be
   drawn (a NaN or negative radius, an infinite x, a group 1.5): exit 2,
   with the file, the point, the quantity and the value named. */
static void test_render_bad_vtp(void **state)
{
    static const struct { const char *array, *bad, *msg; } cases[] = {
        { "Name=\"radius\"", "nan", "point 0: radius = nan; allowed: finite and > 0" },
        { "Name=\"radius\"", "-1e-7", "point 0: radius = -1e-07; allowed: finite and > 0" },
        { "Name=\"group\"", "1.5", "point 0: group = 1.5; allowed: an integer" },
        { "<Points>", "inf", "point 0: x = inf is not finite" },
    };
    char dir[512], path[700], *good, *out = NULL;
    size_t len, c;
    (void)state;
    run_tiny("render_bad", NULL, dir, sizeof dir);
    snprintf(path, sizeof path, "%s/agents_000000.vtp", dir);
    good = slurp(path, &len);
    assert_non_null(good);
    for (c = 0; c < sizeof cases / sizeof cases[0]; c++) {
        /* the first value of the array replaced */
        char *doc = (char *)malloc(len + 64), *a = strstr(good, cases[c].array), *v, *e;
        assert_non_null(a);
        if (!strcmp(cases[c].array, "<Points>")) a = strstr(a, "<DataArray");   /* the positions' array */
        v = strchr(a, '>') + 1;
        while (*v == ' ' || *v == '\n') v++;
        e = v + strcspn(v, " \n");
        snprintf(doc, len + 64, "%.*s%s%s", (int)(v - good), good, cases[c].bad, e);
        spit(path, doc);
        free(doc);
        assert_int_equal(run_ibm(&out, "render %s --quiet", dir), 2);
        if (!strstr(out, cases[c].msg) || !strstr(out, "agents_000000.vtp")) fail_msg("case %zu: %s", c, out);
        free(out);
    }
    spit(path, "<VTKFile>\n");
    assert_int_equal(run_ibm(&out, "render %s --quiet", dir), 2);
    assert_non_null(strstr(out, "agents_000000.vtp does not parse as an agents .vtp file"));
    free(out);
    free(good);
}

/* ---- the resolved scene, check, replicates, a failing run ---------------- */

/* scene.resolved.ini names every key; running it again gives the same stats. */
static void test_resolved_scene_repeats_run(void **state)
{
    char dir[512], dir2[512], path[700], *doc, *out = NULL, *s1, *s2;
    int i;
    (void)state;
    run_tiny("res", "--set output.every=8", dir, sizeof dir);
    snprintf(path, sizeof path, "%s/scene.resolved.ini", dir);
    doc = slurp(path, NULL);
    assert_non_null(doc);
    for (i = 0; i < RN_NKEYS; i++) {
        char pat[96];
        snprintf(pat, sizeof pat, "\n%s = ", rn_keys[i].name);
        assert_non_null(strstr(doc, pat));
    }
    assert_non_null(strstr(doc, "every = 8 "));
    assert_non_null(strstr(doc, "# --set:"));
    assert_non_null(strstr(doc, "seed = 7 "));
    free(doc);
    assert_int_equal(run_ibm(&out, "check %s", path), 0);
    free(out);
    tmp_path(dir2, sizeof dir2, "res2");
    assert_int_equal(run_ibm(NULL, "run %s --out %s --quiet", path, dir2), 0);
    snprintf(path, sizeof path, "%s/stats.csv", dir);
    s1 = slurp(path, NULL);
    snprintf(path, sizeof path, "%s/stats.csv", dir2);
    s2 = slurp(path, NULL);
    assert_non_null(s1);
    assert_non_null(s2);
    strip_wall(s1);
    strip_wall(s2);
    assert_string_equal(s1, s2);
    free(s1);
    free(s2);
}

/* A run into a directory that holds an earlier run's output: the earlier
   frames and the outputs this run does not write are gone, the other files
   stay (the expectation is the set of names, from the scene: 16 steps, a
   frame every 5 and the last). */
static void test_rerun_replaces_old_frames(void **state)
{
    static const char *const gone[] = { "agents_000005.vtp", "fields_000010.vti", "png/side_000015.png", "png/top_000016.png",
                                        "agents_999999.vtp", "run.pvd", "agents.lammpstrj" };
    static const char *const kept[] = { "notes.txt", "agents_final.vtp", "png/side_x.png", "stats.csv", "scene.resolved.ini" };
    char dir[512], path[700];
    size_t k;
    (void)state;
    run_tiny("rerun", NULL, dir, sizeof dir);
    snprintf(path, sizeof path, "%s/png/top_000016.png", dir);
    assert_true(exists(path));   /* the first run's last frame */
    snprintf(path, sizeof path, "%s/agents_999999.vtp", dir); spit(path, "stale");
    snprintf(path, sizeof path, "%s/notes.txt", dir); spit(path, "mine");
    snprintf(path, sizeof path, "%s/agents_final.vtp", dir); spit(path, "mine");
    snprintf(path, sizeof path, "%s/png/side_x.png", dir); spit(path, "mine");
    run_tiny("rerun", "--set output.vtk=false --set output.dump=false --set output.png=false", dir, sizeof dir);
    for (k = 0; k < sizeof gone / sizeof gone[0]; k++) {
        snprintf(path, sizeof path, "%s/%s", dir, gone[k]);
        if (exists(path)) fprintf(stderr, "still there: %s\n", path);
        assert_false(exists(path));
    }
    for (k = 0; k < sizeof kept / sizeof kept[0]; k++) {
        snprintf(path, sizeof path, "%s/%s", dir, kept[k]);
        assert_true(exists(path));
    }
}

static void test_replicates_summary(void **state)
{
    char dir[512], path[700], *out = NULL;
    table t1, t2;
    char *doc, *line;
    int found = 0;
    (void)state;
    tmp_path(dir, sizeof dir, "reps");
    assert_int_equal(run_ibm(&out, "run tests/scenes/tiny.ini --out %s --quiet --replicates 2 --jobs 2 "
                                   "--set output.png=false --set output.vtk=false", dir), 0);
    free(out);
    snprintf(path, sizeof path, "%s/rep-1/stats.csv", dir);
    read_csv(path, &t1);
    snprintf(path, sizeof path, "%s/rep-2/stats.csv", dir);
    read_csv(path, &t2);
    snprintf(path, sizeof path, "%s/rep-2/scene.resolved.ini", dir);
    doc = slurp(path, NULL);
    assert_non_null(strstr(doc, "seed = 8 "));           /* seed + K - 1 */
    free(doc);
    snprintf(path, sizeof path, "%s/summary.csv", dir);
    doc = slurp(path, NULL);
    assert_non_null(doc);
    assert_true(!strncmp(doc, "metric,mean,sd,n\n", 17));
    assert_null(strstr(doc, "wall_"));
    for (line = strtok(doc, "\n"); line; line = strtok(NULL, "\n")) {
        char name[64];
        double mean, sd;
        int n;
        if (sscanf(line, "%63[^,],%lf,%lf,%d", name, &mean, &sd, &n) != 4) continue;
        if (!strcmp(name, "agents") || !strcmp(name, "biofilm_volume_fraction") || !strcmp(name, "mean_height")) {
            double a = cell(&t1, t1.rows - 1, name), b = cell(&t2, t2.rows - 1, name);
            /* two values: mean (a+b)/2, sample sd |a-b|/sqrt(2); 1e-8 for the printed digits */
            assert_int_equal(n, 2);
            assert_true(fabs(mean - 0.5 * (a + b)) <= 1e-8 * fabs(mean) + 1e-30);
            assert_true(fabs(sd - fabs(a - b) / sqrt(2.0)) <= 1e-8 * fabs(mean) + 1e-30);
            found++;
        }
    }
    assert_int_equal(found, 3);
    free(doc);
    free(t1.v);
    free(t2.v);
}

/* With the solver of ibm_grid.h: the substrate field lies between 0 and the
   bulk value (a sink with a Dirichlet top: the maximum principle), each solve
   ends below the tolerance, and the ledger still balances. */
static void test_run_with_solver(void **state)
{
    char dir[512], path[700], *doc;
    table t;
    int r;
    double *S, m0, lo = 1, hi = 0;
    size_t i;
    (void)state;
    run_tiny("grid", "--set grid.mode=solve --set grid.tolerance=1e-8 --set output.png=false", dir, sizeof dir);
    snprintf(path, sizeof path, "%s/stats.csv", dir);
    read_csv(path, &t);
    m0 = cell(&t, 0, "total_mass");
    for (r = 1; r < t.rows; r++) {
        assert_true(ledger_gap(&t, r, m0) <= 1e-12 * cell(&t, r, "total_mass"));
        if (cell(&t, r, "sweeps_S") > 0) assert_true(cell(&t, r, "residual_S") <= 1e-8);
        /* The biology of step r consumed at the field solved after step r-1,
           on the biomass of then: dt times the reaction integral of that
           field (the same rates on the same biomass, summed by agent instead
           of by voxel: round-off, 1e-12 relative). The solve stops at a
           relative residual rel <= tol = 1e-8 (THE RESIDUAL in ibm_grid.h),
           so, as test_grid.c's test_flux_equals_reaction derives, |flux +
           integral R| <= h n tol d_max S_ref: n = 256 voxels of h = 4 um,
           d_max <= 7 D (five faces of D and the Dirichlet top's 2 D, with D =
           1.6e-9 m^2/s, the diffusivity in water, the larger one), S_ref the
           bulk 1e-4 kg/m^3. Sign: uptake < 0 < flux. */
        const double dt = 1000.0, flux = cell(&t, r - 1, "flux_S");
        const double bound = dt * 4e-6 * 256 * 1e-8 * 7 * 1.6e-9 * 1e-4 + 1e-12 * dt * flux;
        assert_true(flux > 0);
        assert_true(fabs(cell(&t, r, "uptake_S") + dt * flux) <= bound);
    }
    assert_true(cell(&t, 1, "sweeps_S") > 0);
    snprintf(path, sizeof path, "%s/fields_000016.vti", dir);
    doc = slurp(path, NULL);
    assert_non_null(doc);
    S = xml_array(doc, "S", 256);
    for (i = 0; i < 256; i++) { if (S[i] < lo) lo = S[i]; if (S[i] > hi) hi = S[i]; }
    assert_true(lo >= 0 && hi <= 1e-4 * (1 + 1e-8));
    assert_true(lo < hi);                         /* the cells consume: the field is not flat */
    free(S);
    free(doc);
    free(t.v);
}

static void test_failed_run_exit_1(void **state)
{
    char dir[512], p[600], *out = NULL, *stats;
    int rows = 0;
    const char *c;
    (void)state;
    tmp_path(dir, sizeof dir, "full");
    /* a pool of 8 agents fills within a few steps: 4 cells of the tiny scene
       divide into 8 at step 5 and would need 12 slots (the message says so) */
    assert_int_equal(run_ibm(&out, "run tests/scenes/tiny.ini --out %s --quiet --set run.capacity=8", dir), 1);
    assert_non_null(strstr(out, "capacity"));
    assert_non_null(strstr(out, "the run failed at step"));
    free(out);
    /* nothing lost: stats.csv holds the header and every step before the one that failed */
    snprintf(p, sizeof p, "%s/stats.csv", dir);
    stats = slurp(p, NULL);
    assert_non_null(stats);
    for (c = stats; *c; c++) rows += *c == '\n';
    assert_true(rows >= 2);                    /* the header and step 0 at least */
    assert_true(strstr(stats, "\n0,0,") != NULL);
    free(stats);
    snprintf(p, sizeof p, "%s/scene.resolved.ini", dir);
    assert_true(exists(p));
}

/* ---- setup ------------------------------------------------------------------- */

static int make_tmp(void **state)
{
    (void)state;
    snprintf(g_tmp, sizeof g_tmp, "/tmp/ibm_test_runner_XXXXXX");
    return mkdtemp(g_tmp) ? 0 : -1;
}

static int remove_tmp(void **state)
{
    char cmd[400];
    (void)state;
    snprintf(cmd, sizeof cmd, "rm -rf '%s'", g_tmp);
    return system(cmd) == 0 ? 0 : -1;
}

/* ---- the output files' number formatting --------------------------------- */

static uint64_t fmt_rng(uint64_t *s)
{
    uint64_t z = (*s += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}

static int fmt_check(double x)
{
    char a[64], b[64];
    int na = rn_g9(a, x), nb = snprintf(b, sizeof b, "%.9g", x);
    if (na != nb || strcmp(a, b) != 0) { fprintf(stderr, "rn_g9(%a) = \"%s\", printf \"%s\"\n", x, a, b); return 1; }
    return 0;
}

/* rn_g9 against the C library's "%.9g" (the independent reference, exact by
   C99 7.19.6.1), on the kinds of value where a shortcut would go wrong:
   every bit pattern at random (all exponents, subnormals, NaNs); the
   runner's magnitudes (1e-20 to 1e6) at random; ties and near-ties at the
   ninth digit ((D + 1/2) 10^k exactly representable, and one ulp either
   side); the edges of every decade (10^k and the doubles next to it,
   999999999.5 10^k); signs, zeros, infinities. rn_u64 against "%llu". */
static void test_number_format_matches_printf(void **state)
{
    uint64_t s = 12345, i, bad = 0;
    int k, j;
    (void)state;
    for (i = 0; i < 1000000; i++) {
        uint64_t bits = fmt_rng(&s);
        double x;
        memcpy(&x, &bits, sizeof x);
        bad += (uint64_t)fmt_check(x);
    }
    for (i = 0; i < 1000000; i++) {
        double m = (double)(fmt_rng(&s) >> 11) * 0x1p-53, e = -20.0 + 26.0 * (double)(fmt_rng(&s) >> 11) * 0x1p-53;
        double x = m * pow(10.0, e);
        bad += (uint64_t)fmt_check(i & 1 ? -x : x);
    }
    for (k = -12; k <= 12; k++) {
        /* D + 1/2 at the ninth digit, times 2^k: exact while it needs few bits */
        for (i = 0; i < 20000; i++) {
            double D = (double)(100000000 + fmt_rng(&s) % 900000000), x = ldexp(D + 0.5, k);
            bad += (uint64_t)fmt_check(x);
            bad += (uint64_t)fmt_check(nextafter(x, 0));
            bad += (uint64_t)fmt_check(nextafter(x, INFINITY));
        }
    }
    for (k = -40; k <= 40; k++) {
        double p = pow(10.0, k), q = 999999999.5 * pow(10.0, k - 9);
        for (j = -3; j <= 3; j++) {
            double x = p, y = q;
            int t;
            for (t = 0; t < (j < 0 ? -j : j); t++) { x = nextafter(x, j < 0 ? 0 : INFINITY); y = nextafter(y, j < 0 ? 0 : INFINITY); }
            bad += (uint64_t)fmt_check(x) + (uint64_t)fmt_check(-x) + (uint64_t)fmt_check(y);
        }
    }
    {
        const double special[] = { 0.0, -0.0, 1.0, -1.0, 0.5, 0.1, 1e-4, 1e-5, 123456789.0, 1234567890.0, 1e9, 1e-300,
                                   4.9406564584124654e-324, 1.7976931348623157e308, 5e-7, 1e-6, 2.5e-16 };
        for (j = 0; j < (int)(sizeof special / sizeof special[0]); j++) bad += (uint64_t)fmt_check(special[j]);
        bad += (uint64_t)fmt_check(INFINITY) + (uint64_t)fmt_check(-INFINITY) + (uint64_t)fmt_check(NAN);
    }
    assert_int_equal(bad, 0);
    for (i = 0; i < 100000; i++) {
        uint64_t v = i < 50000 ? fmt_rng(&s) >> (i % 64) : i;
        char a[32], b[32];
        int na = rn_u64(a, v);
        snprintf(b, sizeof b, "%llu", (unsigned long long)v);
        assert_int_equal(na, (int)strlen(b));
        assert_string_equal(a, b);
    }
    {
        char a[32];
        rn_u64(a, UINT64_MAX);
        assert_string_equal(a, "18446744073709551615");
    }
    {
        /* the buffered writer: the same bytes as fprintf, across its block flushes */
        char pa[512], pb[512], *fa, *fb;
        FILE *f = NULL, *g = NULL;
        rn_out *o;
        size_t la = 0, lb = 0;
        snprintf(pa, sizeof pa, "%s/fmt_a.txt", g_tmp);
        snprintf(pb, sizeof pb, "%s/fmt_b.txt", g_tmp);
        f = fopen(pa, "w"); g = fopen(pb, "w");
        assert_non_null(f); assert_non_null(g);
        o = rn_out_new(f);
        assert_non_null(o);
        for (i = 0; i < 20000; i++) {
            uint64_t v = fmt_rng(&s);
            double x = (double)(v >> 11) * 0x1p-53 * 1e-5;
            long long gi = (long long)(v % 7) - 3;
            rn_out_u64(o, v, ' '); rn_out_i(o, gi, ' '); rn_out_g9(o, x, '\n');
            fprintf(g, "%llu %lld %.9g\n", (unsigned long long)v, gi, x);
        }
        rn_out_flush(o);
        assert_int_equal(o->fail, 0);
        fclose(f); fclose(g); free(o);
        fa = slurp(pa, &la); fb = slurp(pb, &lb);
        assert_non_null(fa); assert_non_null(fb);
        assert_true(la > sizeof ((rn_out *)0)->buf);   /* several blocks */
        assert_int_equal(la, lb);
        assert_memory_equal(fa, fb, la);
        free(fa); free(fb);
    }
}

/* The renderer skips a sphere whose nearest point is behind every pixel of
   its box by the tiles' largest depths (rn_may_show), and keeps its buffers
   from one picture to the next. The independent expectation: the same
   spheres drawn every one (no_cull) into fresh buffers give the same PNG
   bytes. The film is thick (four thousand spheres, most of them hidden in
   either view), its spheres cross the periodic x edge and the top of the
   picture, and the kept buffers first hold a larger picture, so stale
   pixels, tiles or depths would show. */
static void test_render_culling_is_exact(void **state)
{
    enum { N = 4000 };
    static double x[N], y[N], z[N], r[N];
    static int32_t g[N];
    const double lx = 40e-6, ly = 20e-6, lz = 40e-6;
    rn_render_buf kept, fresh;
    rn_agents a;
    uint64_t s = 12345;
    char pa[512], pb[512];
    size_t i;
    int view, round;
    (void)state;
    for (i = 0; i < N; i++) {
        double u[4];
        int k;
        for (k = 0; k < 4; k++) { s = s * 6364136223846793005ull + 1442695040888963407ull; u[k] = (double)(s >> 11) / 9007199254740992.0; }
        x[i] = u[0] * lx; y[i] = u[1] * ly; z[i] = 0.3e-6 + u[2] * u[2] * 14e-6;   /* denser near the substratum */
        r[i] = 0.3e-6 + 0.5e-6 * u[3];
        g[i] = (int32_t)(i % 5);
    }
    a.n = N; a.x = x; a.y = y; a.z = z; a.r = r; a.g = g;
    memset(&kept, 0, sizeof kept);
    snprintf(pa, sizeof pa, "%s/cull_kept.png", g_tmp);
    snprintf(pb, sizeof pb, "%s/cull_all.png", g_tmp);
    for (round = 0; round < 2; round++)
        for (view = 0; view < 4; view++) {
            const int flags = (view & 1 ? RN_VIEW_TOP : RN_VIEW_SIDE) | (view & 2 ? RN_VIEW_FREE : 0);
            const int width = round == 0 ? 300 : 160;   /* the second round into buffers a larger picture filled */
            size_t na, nb;
            char *da, *db;
            memset(&fresh, 0, sizeof fresh);
            fresh.no_cull = 1;
            assert_int_equal(rn_render(&kept, &a, flags, lx, ly, lz, width, "t = 1.00 d", pa), 0);
            assert_int_equal(rn_render(&fresh, &a, flags, lx, ly, lz, width, "t = 1.00 d", pb), 0);
            rn_render_buf_free(&fresh);
            da = slurp(pa, &na); db = slurp(pb, &nb);
            assert_non_null(da); assert_non_null(db);
            assert_true(na == nb && memcmp(da, db, na) == 0);
            free(da); free(db);
        }
    rn_render_buf_free(&kept);
}

int main(int argc, char **argv)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_number_format_matches_printf),
        cmocka_unit_test(test_check_every_key),
        cmocka_unit_test(test_help_lists_every_command),
        cmocka_unit_test(test_valid_scene_checks),
        cmocka_unit_test(test_check_prints_the_papers_groups),
        cmocka_unit_test(test_error_unknown_section),
        cmocka_unit_test(test_error_unknown_key),
        cmocka_unit_test(test_error_malformed_line),
        cmocka_unit_test(test_error_malformed_section),
        cmocka_unit_test(test_error_key_outside_section),
        cmocka_unit_test(test_error_value_not_a_number),
        cmocka_unit_test(test_error_value_not_an_integer),
        cmocka_unit_test(test_error_out_of_range),
        cmocka_unit_test(test_error_bad_choice),
        cmocka_unit_test(test_error_bad_boolean),
        cmocka_unit_test(test_error_missing_value),
        cmocka_unit_test(test_error_missing_required),
        cmocka_unit_test(test_error_duplicate_key),
        cmocka_unit_test(test_error_inconsistent_keys),
        cmocka_unit_test(test_error_key_of_other_kinetics),
        cmocka_unit_test(test_error_bad_set_override),
        cmocka_unit_test(test_error_missing_file),
        cmocka_unit_test(test_error_command_line),
        cmocka_unit_test(test_error_rules),
        cmocka_unit_test(test_error_scene_syntax_more),
        cmocka_unit_test(test_error_output_dir),
        cmocka_unit_test(test_docs_match_key_table),
        cmocka_unit_test(test_shipped_scenes_check),
        cmocka_unit_test(test_run_mass_balance),
        cmocka_unit_test(test_run_quasi_static),
        cmocka_unit_test(test_run_implicit),
        cmocka_unit_test(test_fork_first_row_solver),
        cmocka_unit_test(test_stop_height_and_fork_chain),
        cmocka_unit_test(test_run_capped),
        cmocka_unit_test(test_floc_scene),
        cmocka_unit_test(test_same_seed_same_files),
        cmocka_unit_test(test_vtk_and_dump_read_back),
        cmocka_unit_test(test_png_decodes),
        cmocka_unit_test(test_render_bad_vtp),
        cmocka_unit_test(test_resolved_scene_repeats_run),
        cmocka_unit_test(test_rerun_replaces_old_frames),
        cmocka_unit_test(test_replicates_summary),
        cmocka_unit_test(test_run_with_solver),
        cmocka_unit_test(test_failed_run_exit_1),
        cmocka_unit_test(test_errors_doc),
        cmocka_unit_test(test_render_culling_is_exact),
    };
    const char *slash = strrchr(argv[0], '/');
    (void)argc;
    if (slash) snprintf(g_ibm, sizeof g_ibm, "%.*s/ibm", (int)(slash - argv[0]), argv[0]);
    else snprintf(g_ibm, sizeof g_ibm, "./ibm");
    if (access(g_ibm, X_OK) != 0) {
        fprintf(stderr, "test_runner: %s is missing: build it first (make test builds it)\n", g_ibm);
        return 1;
    }
    return cmocka_run_group_tests_name("runner", tests, make_tmp, remove_tmp);
}
