/* The config macros: IBM_STATIC, IBM_NO_STDIO, a custom IBM_ASSERT and
   IBM_MALLOC/IBM_FREE, all in one unit. (make check compiles IBM_STATIC in
   two units of one program, and checks that IBM_MALLOC without IBM_FREE is
   refused by the compiler.) */
#include <stdarg.h>
#include <stddef.h>
#include <setjmp.h>
#include <stdint.h>
#include <cmocka.h>
#include <stdlib.h>
#include <string.h>

typedef struct { int mallocs, frees; size_t bytes; } alloc_count;
static void *counting_malloc(size_t n, void *ctx)
{
    alloc_count *c = (alloc_count *)ctx;
    c->mallocs++;
    c->bytes += n;
    return malloc(n);
}
static void counting_free(void *p, void *ctx)
{
    ((alloc_count *)ctx)->frees++;
    free(p);
}

#define IBM_STATIC
#define IBM_NO_STDIO
#define IBM_ASSERT(c) mock_assert((int)(c), #c, __FILE__, __LINE__)
#define IBM_MALLOC(sz, ctx) counting_malloc(sz, ctx)
#define IBM_FREE(p, ctx) counting_free(p, ctx)
#define IBM_IMPLEMENTATION
#include "ibm.h"

/* Under IBM_NO_STDIO the writers are not declared: a function of the same
   name but another type would not compile otherwise. */
static int ibm_write_agents_csv(void) { return 42; }

static void test_malloc_free_with_context(void **state)
{
    alloc_count c;
    ibm_world_desc d = ibm_world_default_desc();
    ibm_world *w = NULL;
    (void)state;
    memset(&c, 0, sizeof c);
    d.capacity = 100;
    d.alloc_ctx = &c;
    assert_int_equal(ibm_world_create(&d, &w), IBM_OK);
    assert_int_equal(c.mallocs, 1);                      /* one block for everything */
    assert_true(c.bytes >= ibm_world_mem_size(&d));
    ibm_world_add_agent(w, IBM_HET, 1e-6, 1e-6, 1e-6, 0, NULL);
    {
        double S = 1e-4;
        int i;
        ibm_pool_fill_conc(&w->pool, &S);
        for (i = 0; i < 5; i++) assert_int_equal(ibm_bio_step(w), IBM_OK);
    }
    assert_int_equal(c.mallocs, 1);                      /* nothing allocates in a step */
    ibm_world_destroy(w);
    assert_int_equal(c.frees, 1);
}

static void test_custom_assert_catches_programmer_errors(void **state)
{
    ibm_world_desc d = ibm_world_default_desc();
    ibm_world *w = NULL;
    alloc_count c;
    (void)state;
    memset(&c, 0, sizeof c);
    d.capacity = 4;
    d.alloc_ctx = &c;
    assert_int_equal(ibm_world_create(&d, &w), IBM_OK);
    expect_assert_failure(ibm_pool_get(&w->pool, 3));    /* index beyond count */
    expect_assert_failure(ibm_pool_remove(&w->pool, 0));
    ibm_world_destroy(w);
}

/* NULL where the API takes an object, and a group outside the world's, are
   programmer errors: IBM_ASSERT trips before any dereference (these
   segfaulted, or read past the kinetics' group table, before). */
static void test_null_and_bad_group_trip_the_assert(void **state)
{
    ibm_world_desc d = ibm_world_default_desc();
    ibm_world *w = NULL;
    ibm_stats st;
    alloc_count c;
    size_t order[1] = { 0 };
    unsigned char buf[64];
    ibm_snap_fn fns[1] = { ibm_world_snapshot };
    volatile int below = -1, above = 100;   /* volatile: not folded into a constant out-of-bounds index */
    (void)state;
    memset(&c, 0, sizeof c);
    memset(buf, 0, sizeof buf);
    d.capacity = 4;
    d.alloc_ctx = &c;
    assert_int_equal(ibm_world_create(&d, &w), IBM_OK);
    assert_int_equal(ibm_world_add_agent(w, IBM_HET, 1e-6, 1e-6, 1e-6, 0, NULL), IBM_OK);
    expect_assert_failure(ibm_pool_permute(NULL, order));
    expect_assert_failure(ibm_pool_fill_conc(&w->pool, NULL));   /* one agent, one solute */
    expect_assert_failure(ibm_floc_match(NULL, NULL, NULL, 0, NULL, NULL, NULL, NULL, NULL));
    expect_assert_failure(ibm_world_add_agent(NULL, IBM_HET, 1e-6, 1e-6, 1e-6, 0, NULL));
    expect_assert_failure(ibm_world_step(NULL));
    expect_assert_failure(ibm_run(NULL, NULL, NULL));
    expect_assert_failure(ibm_world_stats(NULL, &st));
    expect_assert_failure(ibm_world_stats(w, NULL));
    expect_assert_failure(ibm_kinetics_validate(NULL, NULL));
    expect_assert_failure(ibm_snapshot_load(NULL, NULL, 1, buf, sizeof buf, NULL));
    expect_assert_failure(ibm_snapshot_size(fns, NULL, 1));
    expect_assert_failure(ibm_world_radius(w, below, 1e-15));
    expect_assert_failure(ibm_world_radius(w, w->kin.n_groups, 1e-15));
    expect_assert_failure(ibm_world_outer_radius(w, below, 1e-15, 1e-16));
    expect_assert_failure(ibm_world_mass_of_diameter(w, above, 1e-6));
    /* and the valid calls still go through */
    assert_true(ibm_world_radius(w, w->kin.n_groups - 1, 1e-15) > 0);
    ibm_world_destroy(w);
}

static char last_msg[256];
static void keep(void *user, ibm_log_level level, const char *msg)
{
    (void)user; (void)level;
    strncpy(last_msg, msg, sizeof last_msg - 1);
}

static void test_no_stdio_still_logs_numbers(void **state)
{
    ibm_world_desc d = ibm_world_default_desc();
    ibm_world *w = NULL;
    (void)state;
    assert_int_equal(ibm_write_agents_csv(), 42);
    d.capacity = 0;
    d.logger.fn = keep;
    assert_int_equal(ibm_world_create(&d, &w), IBM_ERR_INVALID);
    assert_string_equal(last_msg, "world: capacity = 0; set the maximum number of agents");
    d.capacity = 4;
    d.box.ly = -2e-6;
    assert_int_equal(ibm_world_create(&d, &w), IBM_ERR_INVALID);
    assert_string_equal(last_msg, "world: box 0.0001 x -2e-06 x 0.0001 m must be > 0 in every direction");
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_malloc_free_with_context),
        cmocka_unit_test(test_custom_assert_catches_programmer_errors),
        cmocka_unit_test(test_null_and_bad_group_trip_the_assert),
        cmocka_unit_test(test_no_stdio_still_logs_numbers),
    };
    return cmocka_run_group_tests_name("config macros", tests, NULL, NULL);
}
