/* Writes valid snapshots as the seed corpus of fuzz_snapshot (run by hand:
   the corpus is committed). */
#define IBM_IMPLEMENTATION
#include "ibm.h"
#include <stdio.h>
#include <stdlib.h>

int main(int argc, char **argv)
{
    int agents;
    const char *dir = argc > 1 ? argv[1] : ".";
    for (agents = 0; agents <= 8; agents += 4) {
        ibm_world_desc d = ibm_world_default_desc();
        ibm_world *w = NULL;
        ibm_snap_fn fns[1] = { ibm_world_snapshot };
        void *objs[1];
        size_t n, i;
        unsigned char *buf;
        char path[512];
        FILE *f;
        d.capacity = 64;
        if (ibm_world_create(&d, &w) != IBM_OK) return 1;
        for (i = 0; i < (size_t)agents; i++) ibm_world_add_agent(w, IBM_HET, 1e-6 * (double)(i + 1), 1e-6, 1e-6, 0, NULL);
        ibm_world_add_phase(w, "biology", ibm_bio_phase, NULL, 1, 0);
        ibm_world_step(w);
        objs[0] = w;
        n = ibm_snapshot_size(fns, objs, 1);
        buf = (unsigned char *)malloc(n);
        if (ibm_snapshot_save(fns, objs, 1, buf, n, &n, NULL) != IBM_OK) return 1;
        /* the magic starts with the odd byte 0x49, so the fuzzer repairs the CRC of these seeds */
        snprintf(path, sizeof path, "%s/world_%d.snap", dir, agents);
        f = fopen(path, "wb");
        if (!f) return 1;
        fwrite(buf, 1, n, f);
        fclose(f);
        free(buf);
        ibm_world_destroy(w);
    }
    return 0;
}
