/* tests/crc32_ref.h - CRC-32 bit by bit, from its definition (IEEE 802.3,
   reflected polynomial 0xEDB88320, initial and final complement): the
   independent reference for ibm_crc32 (test_ibm.c) and for the runner's
   PNG chunks (test_runner.c). */
#ifndef TESTS_CRC32_REF_H
#define TESTS_CRC32_REF_H

#include <stddef.h>
#include <stdint.h>

static uint32_t crc32_ref(const unsigned char *p, size_t n)
{
    uint32_t c = 0xFFFFFFFFu;
    size_t i;
    int b;
    for (i = 0; i < n; i++) {
        c ^= p[i];
        for (b = 0; b < 8; b++) c = (c >> 1) ^ (0xEDB88320u & (0u - (c & 1u)));
    }
    return ~c;
}

#endif
