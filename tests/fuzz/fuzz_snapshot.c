/* libFuzzer target: the snapshot loader. Any bytes must give IBM_OK or an
   error, never a crash, a sanitizer report or a partial load. When the first
   byte is odd the target repairs the header's length and the CRC, so that
   the fuzzer gets past the checksum into the section parser. */
#define IBM_IMPLEMENTATION
#include "ibm.h"
#include <stdlib.h>
#include <string.h>

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    static ibm_world *w = NULL;
    ibm_snap_fn fns[1] = { ibm_world_snapshot };
    void *objs[1];
    unsigned char *buf;
    uint64_t step0, count0;
    if (!w) {
        ibm_world_desc d = ibm_world_default_desc();
        d.capacity = 64;
        if (ibm_world_create(&d, &w) != IBM_OK) abort();
    }
    if (size == 0) return 0;
    buf = (unsigned char *)malloc(size);
    memcpy(buf, data, size);
    if ((data[0] & 1) && size >= 36) {
        uint64_t total = size;
        uint32_t crc;
        memcpy(buf + 24, &total, 8);                 /* header: magic 8, 4 x u32, total */
        crc = ibm_crc32(0, buf, size - 4);
        memcpy(buf + size - 4, &crc, 4);
    }
    step0 = w->step;
    count0 = w->pool.count;
    objs[0] = w;
    if (ibm_snapshot_load(fns, objs, 1, buf, size, NULL) != IBM_OK) {
        /* an error must leave the world as it was */
        if (w->step != step0 || w->pool.count != count0) abort();
    }
    if (w->pool.count > w->pool.capacity) abort();
    free(buf);
    return 0;
}
