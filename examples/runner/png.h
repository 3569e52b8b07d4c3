/* runner/png.h - a small PNG encoder with no library: CRC-32, Adler-32, and a
   deflate stream of one fixed-Huffman block with greedy LZ77 matching.

   Renders are mostly flat background and smooth shading, so the per-row
   filter (None, Sub or Up, whichever has the smallest sum of absolute
   values) turns most of a row into zeros or small repeats, and LZ77 with the
   fixed code then gets a 10x to 50x reduction without the code for dynamic
   Huffman tables. Part of examples/ibm.c (one translation unit). */
#ifndef RN_PNG_H
#define RN_PNG_H

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <stdint.h>

static uint32_t rn_crc_table[256];
static int rn_crc_ready;

static uint32_t rn_crc32_update(uint32_t crc, const unsigned char *p, size_t n)
{
    size_t i;
    if (!rn_crc_ready) {
        uint32_t c, k;
        int j;
        for (k = 0; k < 256; k++) {
            c = k;
            for (j = 0; j < 8; j++) c = (c & 1) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
            rn_crc_table[k] = c;
        }
        rn_crc_ready = 1;
    }
    crc = ~crc;
    for (i = 0; i < n; i++) crc = rn_crc_table[(crc ^ p[i]) & 0xFF] ^ (crc >> 8);
    return ~crc;
}

static uint32_t rn_adler32(const unsigned char *p, size_t n)
{
    uint32_t a = 1, b = 0;
    size_t i;
    for (i = 0; i < n; i++) {
        a += p[i];
        if (a >= 65521u) a -= 65521u;
        b += a;
        if (b >= 65521u) b -= 65521u;
    }
    return (b << 16) | a;
}

/* ---- a growing byte buffer and an LSB-first bit writer ----------------- */

typedef struct rn_bytes { unsigned char *p; size_t n, cap; int fail; } rn_bytes;

static void rn_bytes_put(rn_bytes *b, const void *src, size_t n)
{
    if (b->fail) return;
    if (b->n + n > b->cap) {
        size_t cap = b->cap ? b->cap : 4096;
        unsigned char *q;
        while (cap < b->n + n) cap *= 2;
        q = (unsigned char *)realloc(b->p, cap);
        if (!q) { b->fail = 1; return; }
        b->p = q;
        b->cap = cap;
    }
    memcpy(b->p + b->n, src, n);
    b->n += n;
}

static void rn_bytes_u8(rn_bytes *b, unsigned v) { unsigned char c = (unsigned char)v; rn_bytes_put(b, &c, 1); }

static void rn_bytes_be32(rn_bytes *b, uint32_t v)
{
    unsigned char c[4];
    c[0] = (unsigned char)(v >> 24); c[1] = (unsigned char)(v >> 16); c[2] = (unsigned char)(v >> 8); c[3] = (unsigned char)v;
    rn_bytes_put(b, c, 4);
}

typedef struct rn_bits { rn_bytes *out; uint32_t acc; int n; } rn_bits;

static void rn_bits_put(rn_bits *w, uint32_t v, int n)    /* v's low n bits, LSB first */
{
    w->acc |= v << w->n;
    w->n += n;
    while (w->n >= 8) { rn_bytes_u8(w->out, w->acc & 0xFF); w->acc >>= 8; w->n -= 8; }
}

/* A Huffman code is sent most significant bit first. */
static void rn_bits_code(rn_bits *w, uint32_t code, int n)
{
    uint32_t r = 0;
    int i;
    for (i = 0; i < n; i++) r |= ((code >> i) & 1u) << (n - 1 - i);
    rn_bits_put(w, r, n);
}

static void rn_bits_flush(rn_bits *w)
{
    if (w->n > 0) rn_bytes_u8(w->out, w->acc & 0xFF);
    w->acc = 0;
    w->n = 0;
}

/* ---- deflate, one fixed-Huffman block (RFC 1951, 3.2.6) ---------------- */

static const unsigned short rn_len_base[29] = { 3, 4, 5, 6, 7, 8, 9, 10, 11, 13, 15, 17, 19, 23, 27, 31, 35, 43, 51, 59,
                                                67, 83, 99, 115, 131, 163, 195, 227, 258 };
static const unsigned char rn_len_extra[29] = { 0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 2, 3, 3, 3, 3, 4, 4, 4, 4, 5, 5, 5, 5, 0 };
static const unsigned short rn_dist_base[30] = { 1, 2, 3, 4, 5, 7, 9, 13, 17, 25, 33, 49, 65, 97, 129, 193, 257, 385, 513, 769,
                                                 1025, 1537, 2049, 3073, 4097, 6145, 8193, 12289, 16385, 24577 };
static const unsigned char rn_dist_extra[30] = { 0, 0, 0, 0, 1, 1, 2, 2, 3, 3, 4, 4, 5, 5, 6, 6, 7, 7, 8, 8, 9, 9, 10, 10, 11, 11, 12, 12, 13, 13 };

static void rn_fixed_lit(rn_bits *w, unsigned v)
{
    if (v < 144) rn_bits_code(w, 0x30 + v, 8);
    else if (v < 256) rn_bits_code(w, 0x190 + (v - 144), 9);
    else if (v < 280) rn_bits_code(w, v - 256, 7);
    else rn_bits_code(w, 0xC0 + (v - 280), 8);
}

static void rn_fixed_match(rn_bits *w, unsigned len, unsigned dist)
{
    int c = 28, d = 29;
    while (rn_len_base[c] > len) c--;
    rn_fixed_lit(w, 257u + (unsigned)c);
    rn_bits_put(w, len - rn_len_base[c], rn_len_extra[c]);
    while (rn_dist_base[d] > dist) d--;
    rn_bits_code(w, (uint32_t)d, 5);
    rn_bits_put(w, dist - rn_dist_base[d], rn_dist_extra[d]);
}

#define RN_HASH_BITS 15
static int rn_deflate(const unsigned char *in, size_t n, rn_bytes *out)
{
    int32_t *head = (int32_t *)malloc(sizeof(int32_t) << RN_HASH_BITS);
    int32_t *prev = (int32_t *)malloc(sizeof(int32_t) * 32768);
    rn_bits w;
    size_t i = 0;
    if (!head || !prev) { free(head); free(prev); return -1; }
    for (i = 0; i < ((size_t)1 << RN_HASH_BITS); i++) head[i] = -1;
    w.out = out; w.acc = 0; w.n = 0;
    rn_bits_put(&w, 1, 1);        /* BFINAL */
    rn_bits_put(&w, 1, 2);        /* BTYPE 01: fixed Huffman */
    i = 0;
    while (i < n) {
        unsigned best = 0, bdist = 0;
        if (i + 3 <= n) {
            uint32_t h = ((uint32_t)in[i] << 16 | (uint32_t)in[i + 1] << 8 | in[i + 2]) * 2654435761u >> (32 - RN_HASH_BITS);
            int32_t cand = head[h];
            int chain = 16;
            while (cand >= 0 && i - (size_t)cand <= 32768 && chain-- > 0) {
                size_t c = (size_t)cand;
                unsigned l = 0, lim = (unsigned)(n - i < 258 ? n - i : 258);
                while (l < lim && in[c + l] == in[i + l]) l++;
                if (l > best) { best = l; bdist = (unsigned)(i - c); if (l == lim) break; }
                cand = prev[c & 32767];
                if (cand >= 0 && (size_t)cand >= c) break;
            }
            prev[i & 32767] = head[h];
            head[h] = (int32_t)i;
        }
        if (best >= 3) {
            size_t k, end = i + best;
            rn_fixed_match(&w, best, bdist);
            /* index the skipped positions, so that later matches can find them */
            for (k = i + 1; k < end && k + 3 <= n; k++) {
                uint32_t h = ((uint32_t)in[k] << 16 | (uint32_t)in[k + 1] << 8 | in[k + 2]) * 2654435761u >> (32 - RN_HASH_BITS);
                prev[k & 32767] = head[h];
                head[h] = (int32_t)k;
            }
            i = end;
        } else {
            rn_fixed_lit(&w, in[i]);
            i++;
        }
    }
    rn_fixed_lit(&w, 256);        /* end of block */
    rn_bits_flush(&w);
    free(head);
    free(prev);
    return out->fail ? -1 : 0;
}

/* ---- PNG --------------------------------------------------------------- */

static void rn_png_chunk(rn_bytes *b, const char *type, const unsigned char *data, size_t n)
{
    uint32_t crc;
    rn_bytes_be32(b, (uint32_t)n);
    rn_bytes_put(b, type, 4);
    if (n) rn_bytes_put(b, data, n);
    crc = rn_crc32_update(0, (const unsigned char *)type, 4);
    crc = rn_crc32_update(crc, data, n);
    rn_bytes_be32(b, crc);
}

/* Writes an 8-bit RGB image (w x h, rows top to bottom) to path. 0 or -1. */
static int rn_png_write(const char *path, const unsigned char *rgb, int w, int h)
{
    size_t stride = (size_t)w * 3, rawn = (size_t)h * (stride + 1), y, x;
    unsigned char *raw = (unsigned char *)malloc(rawn), ihdr[13];
    rn_bytes z = { 0, 0, 0, 0 }, png = { 0, 0, 0, 0 };
    FILE *f;
    int ok;
    if (!raw) return -1;
    for (y = 0; y < (size_t)h; y++) {
        const unsigned char *row = rgb + y * stride, *up = y ? row - stride : NULL;
        unsigned char *o = raw + y * (stride + 1);
        unsigned long cost[3] = { 0, 0, 0 };
        int best = 0, k;
        for (x = 0; x < stride; x++) {
            unsigned char s = (unsigned char)(row[x] - (x >= 3 ? row[x - 3] : 0));
            unsigned char u = (unsigned char)(row[x] - (up ? up[x] : 0));
            cost[0] += row[x] < 128 ? row[x] : 256u - row[x];
            cost[1] += s < 128 ? s : 256u - s;
            cost[2] += u < 128 ? u : 256u - u;
        }
        for (k = 1; k < 3; k++) if (cost[k] < cost[best]) best = k;
        o[0] = (unsigned char)best;
        for (x = 0; x < stride; x++) {
            unsigned char v = row[x];
            if (best == 1) v = (unsigned char)(row[x] - (x >= 3 ? row[x - 3] : 0));
            else if (best == 2) v = (unsigned char)(row[x] - (up ? up[x] : 0));
            o[1 + x] = v;
        }
    }
    rn_bytes_u8(&z, 0x78);        /* zlib: deflate, 32K window */
    rn_bytes_u8(&z, 0x01);        /* no dictionary, fastest; (0x78 << 8 | 0x01) % 31 == 0 */
    if (rn_deflate(raw, rawn, &z) < 0) { free(raw); free(z.p); return -1; }
    rn_bytes_be32(&z, rn_adler32(raw, rawn));
    free(raw);

    rn_bytes_put(&png, "\x89PNG\r\n\x1a\n", 8);
    ihdr[0] = (unsigned char)(w >> 24); ihdr[1] = (unsigned char)(w >> 16); ihdr[2] = (unsigned char)(w >> 8); ihdr[3] = (unsigned char)w;
    ihdr[4] = (unsigned char)(h >> 24); ihdr[5] = (unsigned char)(h >> 16); ihdr[6] = (unsigned char)(h >> 8); ihdr[7] = (unsigned char)h;
    ihdr[8] = 8;                  /* bit depth */
    ihdr[9] = 2;                  /* colour type: RGB */
    ihdr[10] = ihdr[11] = ihdr[12] = 0;
    rn_png_chunk(&png, "IHDR", ihdr, 13);
    rn_png_chunk(&png, "IDAT", z.p, z.n);
    rn_png_chunk(&png, "IEND", NULL, 0);
    free(z.p);
    if (png.fail) { free(png.p); return -1; }
    f = fopen(path, "wb");
    if (!f) { free(png.p); return -1; }
    ok = fwrite(png.p, 1, png.n, f) == png.n;
    if (fclose(f) != 0) ok = 0;
    free(png.p);
    return ok ? 0 : -1;
}

#endif /* RN_PNG_H */
