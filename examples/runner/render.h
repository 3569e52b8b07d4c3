/* runner/render.h - a software renderer of the agents: orthographic side and
   top views of shaded spheres with a depth buffer, 2x2 supersampling, depth
   outlines, a legend, a scale bar and a time label; written as PNG.

   Colours are the paper's: blue bacteria (HET), red AOB, green NOB, grey EPS,
   cyan inert. Part of examples/ibm.c (one translation unit). */
#ifndef RN_RENDER_H
#define RN_RENDER_H

#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <float.h>
#include "png.h"

typedef struct rn_agents {
    size_t n;
    const double *x, *y, *z, *r;
    const int32_t *g;
} rn_agents;

enum { RN_VIEW_SIDE = 0, RN_VIEW_TOP = 1 };
/* or'ed into the view: no substratum (a floc): the side view shows the
   whole height lz without the ground band, the top view water, not ground */
enum { RN_VIEW_FREE = 4 };

static void rn_group_colour(int g, float c[3])
{
    static const float pal[6][3] = {
        { 0.16f, 0.36f, 0.86f },   /* HET: blue */
        { 0.86f, 0.16f, 0.14f },   /* AOB: red */
        { 0.18f, 0.70f, 0.22f },   /* NOB: green */
        { 0.70f, 0.70f, 0.70f },   /* EPS: grey */
        { 0.10f, 0.80f, 0.86f },   /* inert: cyan */
        { 0.80f, 0.50f, 0.10f },   /* any other group: orange */
    };
    int k = g >= 0 && g < 5 ? g : 5;
    c[0] = pal[k][0]; c[1] = pal[k][1]; c[2] = pal[k][2];
}

/* 5 x 7 glyphs, one byte per row, bit 4 the leftmost column. */
static const char rn_glyph_chars[] = "0123456789.=:% dumthNagensiopvlrcfxyzHETAOBPSI-";
static const unsigned char rn_glyphs[][7] = {
    { 0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E }, { 0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E },
    { 0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F }, { 0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E },
    { 0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02 }, { 0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E },
    { 0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E }, { 0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08 },
    { 0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E }, { 0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C },
    { 0, 0, 0, 0, 0, 0x0C, 0x0C }, { 0, 0, 0x1F, 0, 0x1F, 0, 0 }, { 0, 0x0C, 0x0C, 0, 0x0C, 0x0C, 0 },
    { 0x18, 0x19, 0x02, 0x04, 0x08, 0x13, 0x03 }, { 0, 0, 0, 0, 0, 0, 0 },
    { 0x01, 0x01, 0x0D, 0x13, 0x11, 0x11, 0x0F }, { 0, 0, 0x11, 0x11, 0x11, 0x13, 0x0D },
    { 0, 0, 0x1A, 0x15, 0x15, 0x11, 0x11 }, { 0x08, 0x08, 0x1C, 0x08, 0x08, 0x09, 0x06 },
    { 0x10, 0x10, 0x16, 0x19, 0x11, 0x11, 0x11 }, { 0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11 },
    { 0, 0, 0x0E, 0x01, 0x0F, 0x11, 0x0F }, { 0, 0x0F, 0x11, 0x11, 0x0F, 0x01, 0x0E },
    { 0, 0, 0x0E, 0x11, 0x1F, 0x10, 0x0E }, { 0, 0, 0x16, 0x19, 0x11, 0x11, 0x11 },
    { 0, 0, 0x0E, 0x10, 0x0E, 0x01, 0x1E }, { 0x04, 0, 0x0C, 0x04, 0x04, 0x04, 0x0E },
    { 0, 0, 0x0E, 0x11, 0x11, 0x11, 0x0E }, { 0, 0, 0x1E, 0x11, 0x1E, 0x10, 0x10 },
    { 0, 0, 0x11, 0x11, 0x11, 0x0A, 0x04 }, { 0x0C, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E },
    { 0, 0, 0x16, 0x19, 0x10, 0x10, 0x10 }, { 0, 0, 0x0E, 0x10, 0x10, 0x11, 0x0E },
    { 0x06, 0x09, 0x08, 0x1C, 0x08, 0x08, 0x08 }, { 0, 0, 0x11, 0x0A, 0x04, 0x0A, 0x11 },
    { 0, 0, 0x11, 0x11, 0x0F, 0x01, 0x0E }, { 0, 0, 0x1F, 0x02, 0x04, 0x08, 0x1F },
    { 0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11 }, { 0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F },
    { 0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04 }, { 0x0E, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11 },
    { 0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E }, { 0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E },
    { 0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10 }, { 0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E },
    { 0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E }, { 0, 0, 0, 0x1F, 0, 0, 0 },
};

typedef struct rn_canvas { int w, h; unsigned char *rgb; } rn_canvas;

static void rn_put(rn_canvas *c, int x, int y, const float col[3], float a)
{
    unsigned char *p;
    int k;
    if (x < 0 || y < 0 || x >= c->w || y >= c->h) return;
    p = c->rgb + ((size_t)y * (size_t)c->w + (size_t)x) * 3;
    for (k = 0; k < 3; k++) p[k] = (unsigned char)(p[k] * (1 - a) + 255.0f * col[k] * a + 0.5f);
}

static int rn_text(rn_canvas *c, int x, int y, int scale, const char *s, const float col[3])
{
    for (; *s; s++) {
        const char *at = strchr(rn_glyph_chars, *s);
        int gy, gx, sy, sx;
        if (at && *s) {
            const unsigned char *gl = rn_glyphs[at - rn_glyph_chars];
            for (gy = 0; gy < 7; gy++)
                for (gx = 0; gx < 5; gx++)
                    if (gl[gy] & (0x10 >> gx))
                        for (sy = 0; sy < scale; sy++)
                            for (sx = 0; sx < scale; sx++) rn_put(c, x + gx * scale + sx, y + gy * scale + sy, col, 1);
        }
        x += 6 * scale;
    }
    return x;
}

static void rn_rect(rn_canvas *c, int x0, int y0, int x1, int y1, const float col[3], float a)
{
    int x, y;
    for (y = y0; y < y1; y++) for (x = x0; x < x1; x++) rn_put(c, x, y, col, a);
}

static void rn_disc(rn_canvas *c, int cx, int cy, int r, const float col[3])
{
    int x, y;
    for (y = -r; y <= r; y++)
        for (x = -r; x <= r; x++) {
            float d = sqrtf((float)(x * x + y * y)) - (float)r + 0.5f;
            if (d < 1) rn_put(c, cx + x, cy + y, col, d <= 0 ? 1 : 1 - d);
        }
}

/* The height of the side view (m): the box, cropped to what the biofilm
   needs in steps of lz/8 (at least a quarter of the box) so that frames of a run
   mostly share one size. */
static double rn_side_height(const rn_agents *a, double lz)
{
    double top = 0, h;
    size_t i;
    for (i = 0; i < a->n; i++) if (a->z[i] + a->r[i] > top) top = a->z[i] + a->r[i];
    h = ceil(1.25 * top / (lz / 8)) * (lz / 8);
    if (h < lz / 4) h = lz / 4;
    if (h > lz) h = lz;
    return h;
}

/* The spheres' drawing order, nearest first: a counting sort of the key
   d - r (the depth of the sphere's nearest point) into RN_DRAW_BUCKETS
   buckets over its range, the index order within a bucket. O(n) and fixed
   by the state (no comparison sort's ties to break). */
#define RN_DRAW_BUCKETS 1024
static double rn_draw_key(const rn_agents *a, int view, size_t i)
{
    return (view == RN_VIEW_SIDE ? a->y[i] : -a->z[i]) - a->r[i];
}
/* the bucket of key k, 0 .. RN_DRAW_BUCKETS - 1 (0 for a NaN or an
   infinite key, which `ibm render` could read from an edited .vtp) */
static int rn_draw_bucket(double k, double lo, double f)
{
    const double b = (k - lo) * f;
    if (!(b >= 0)) return 0;
    return b < RN_DRAW_BUCKETS - 1 ? (int)b : RN_DRAW_BUCKETS - 1;
}
static int rn_draw_order(const rn_agents *a, int view, size_t *ord)
{
    size_t *start = (size_t *)calloc(RN_DRAW_BUCKETS + 1, sizeof(size_t)), i;
    double lo = DBL_MAX, hi = -DBL_MAX, f;
    int b;
    if (!start) return -1;
    for (i = 0; i < a->n; i++) {
        const double k = rn_draw_key(a, view, i);
        if (k < lo) lo = k;
        if (k > hi) hi = k;
    }
    f = hi > lo && hi - lo < DBL_MAX ? (RN_DRAW_BUCKETS - 1) / (hi - lo) : 0;
    for (i = 0; i < a->n; i++) start[rn_draw_bucket(rn_draw_key(a, view, i), lo, f) + 1]++;
    for (b = 0; b < RN_DRAW_BUCKETS; b++) start[b + 1] += start[b];
    for (i = 0; i < a->n; i++) ord[start[rn_draw_bucket(rn_draw_key(a, view, i), lo, f)]++] = i;
    free(start);
    return 0;
}

/* The depth buffer's tiles of RN_TILE x RN_TILE pixels, each with the
   largest depth of its pixels (FLT_MAX while one shows the background): a
   sphere whose nearest point d - r is at or behind the largest depth of
   every tile under its box is at or behind every pixel there, so each of
   its pixels would be rejected by the first comparison of the pixel loop,
   and it is skipped whole. The same pixels, and most of the spheres of a
   thick film are hidden (Fig. 4(b) at 12.7 days: 129k agents, of which a
   few thousand show). A drawn sphere only lowers depths, so a tile's
   maximum is recomputed only when it is next asked for (dirty). */
#define RN_TILE 8
typedef struct rn_tiles {
    int tw, th;             /* tiles across and down */
    float *max;             /* largest depth per tile */
    unsigned char *dirty;   /* a sphere drew into the tile since its max was taken */
} rn_tiles;

static float rn_tile_max(rn_tiles *t, const float *depth, int W, int H, int tx, int ty)
{
    const size_t k = (size_t)ty * (size_t)t->tw + (size_t)tx;
    if (t->dirty[k]) {
        const int x1 = (tx + 1) * RN_TILE < W ? (tx + 1) * RN_TILE : W, y1 = (ty + 1) * RN_TILE < H ? (ty + 1) * RN_TILE : H;
        float m = -FLT_MAX;
        int x, y;
        for (y = ty * RN_TILE; y < y1; y++)
            for (x = tx * RN_TILE; x < x1; x++)
                if (depth[(size_t)y * (size_t)W + (size_t)x] > m) m = depth[(size_t)y * (size_t)W + (size_t)x];
        t->max[k] = m;
        t->dirty[k] = 0;
    }
    return t->max[k];
}

/* Whether a sphere whose nearest point is at `near` may show in the
   pixels [x0, x1] x [y0, y1] (false: at or behind every one of them). */
static int rn_may_show(rn_tiles *t, const float *depth, int W, int H, int x0, int x1, int y0, int y1, double near)
{
    int tx, ty;
    for (ty = y0 / RN_TILE; ty <= y1 / RN_TILE; ty++)
        for (tx = x0 / RN_TILE; tx <= x1 / RN_TILE; tx++)
            if (!(near >= rn_tile_max(t, depth, W, H, tx, ty))) return 1;
    return 0;
}

static void rn_tiles_touch(rn_tiles *t, int x0, int x1, int y0, int y1)
{
    int tx, ty;
    for (ty = y0 / RN_TILE; ty <= y1 / RN_TILE; ty++)
        for (tx = x0 / RN_TILE; tx <= x1 / RN_TILE; tx++) t->dirty[(size_t)ty * (size_t)t->tw + (size_t)tx] = 1;
}

/* The renderer's buffers, kept from one picture to the next: a frame of
   Fig. 4(b) needs about 50 MB of them per view, and fresh pages each time
   cost more than drawing the spheres (page faults and the kernel's zeroing:
   about half of a render). A zeroed rn_render_buf is empty; rn_render_buf_free
   releases it. */
typedef struct rn_render_buf {
    float *depth, *col, *shade, *tmax;
    unsigned char *dirty, *rgb;
    size_t *ord;
    size_t cap_depth, cap_col, cap_shade, cap_tmax, cap_dirty, cap_rgb, cap_ord;   /* in elements */
    int no_cull;            /* draw every sphere, hidden or not (the tests' reference for rn_may_show) */
} rn_render_buf;

static void rn_render_buf_free(rn_render_buf *b)
{
    free(b->depth); free(b->col); free(b->shade); free(b->tmax); free(b->dirty); free(b->rgb); free(b->ord);
    memset(b, 0, sizeof *b);
}

/* *p to at least `need` elements of `size` bytes (its contents not kept); 0 or -1 */
static int rn_buf_reserve(void **p, size_t *cap, size_t need, size_t size)
{
    void *q;
    if (need <= *cap && *p) return 0;
    q = malloc(need * size);
    if (!q) return -1;
    free(*p);
    *p = q;
    *cap = need;
    return 0;
}

/* Renders one view to path, in buf's buffers. label: the first line of text (time etc.).
   The spheres are drawn nearest first (rn_draw_order), so that most hidden
   pixels are rejected by one comparison (the sphere's nearest point,
   d - r, already behind the pixel's depth) before the square root, and
   most hidden spheres by the tiles' depths (rn_may_show). A pixel
   shows the nearest sphere; where two surfaces meet there within the
   z-buffer's single precision, the one drawn first, so the order is part
   of the picture (fixed by the state, as the positions are). */
static int rn_render(rn_render_buf *buf, const rn_agents *a, int view_flags, double lx, double ly, double lz, int width, const char *label, const char *path)
{
    const int ss = 2, free_view = (view_flags & RN_VIEW_FREE) != 0, view = view_flags & ~RN_VIEW_FREE;
    const int strip = view == RN_VIEW_SIDE && !free_view ? 6 : 0;     /* substratum band (output pixels) */
    double hw = view == RN_VIEW_SIDE ? (free_view ? lz : rn_side_height(a, lz)) : ly;
    double scale = (double)(width * ss) / lx, dmax = view == RN_VIEW_SIDE ? ly : lz;
    int W = width * ss, Hs = (int)ceil(hw * scale), H = Hs + strip * ss, x, y, k, gpresent[8] = { 0 };
    const size_t npx = (size_t)W * (size_t)H;
    float *depth, *col, *shade;
    size_t *ord;
    rn_tiles tl;
    rn_canvas cv;
    size_t i, o;
    int rc, fs, hb, img;
    const float L[3] = { -0.42f, 0.62f, 0.66f };
    float Hv[3], hn;
    double ztop = 1e-30, zlow = free_view ? DBL_MAX : 0;
    tl.tw = (W + RN_TILE - 1) / RN_TILE; tl.th = (Hs + RN_TILE - 1) / RN_TILE;
    {
        const size_t nt = (size_t)tl.tw * (size_t)tl.th + 1;
        if (rn_buf_reserve((void **)&buf->depth, &buf->cap_depth, npx, sizeof(float)) < 0 ||
            rn_buf_reserve((void **)&buf->shade, &buf->cap_shade, npx, sizeof(float)) < 0 ||
            rn_buf_reserve((void **)&buf->col, &buf->cap_col, 3 * npx, sizeof(float)) < 0 ||
            rn_buf_reserve((void **)&buf->tmax, &buf->cap_tmax, nt, sizeof(float)) < 0 ||
            rn_buf_reserve((void **)&buf->dirty, &buf->cap_dirty, nt, 1) < 0 ||
            rn_buf_reserve((void **)&buf->ord, &buf->cap_ord, a->n ? a->n : 1, sizeof(size_t)) < 0) return -1;
    }
    depth = buf->depth; col = buf->col; shade = buf->shade; ord = buf->ord;
    tl.max = buf->tmax; tl.dirty = buf->dirty;
    if (rn_draw_order(a, view, ord) < 0) return -1;
    for (k = 0; k < tl.tw * tl.th; k++) { tl.max[k] = FLT_MAX; tl.dirty[k] = 0; }   /* all background */
    hn = sqrtf(L[0] * L[0] + L[1] * L[1] + (L[2] + 1) * (L[2] + 1));
    Hv[0] = L[0] / hn; Hv[1] = L[1] / hn; Hv[2] = (L[2] + 1) / hn;

    /* background: a soft sky gradient over a dark substratum (side), or the
       substratum seen from above (top) */
    for (y = 0; y < H; y++) {
        float t = (float)y / (float)(Hs > 1 ? Hs - 1 : 1), bg[3];
        if (view == RN_VIEW_SIDE && y >= Hs) { bg[0] = 0.36f; bg[1] = 0.33f; bg[2] = 0.30f; }
        else if (view == RN_VIEW_SIDE || free_view) { bg[0] = 0.97f - 0.10f * t; bg[1] = 0.98f - 0.08f * t; bg[2] = 1.0f - 0.05f * t; }
        else { bg[0] = 0.83f; bg[1] = 0.81f; bg[2] = 0.77f; }
        for (x = 0; x < W; x++) {
            size_t p = (size_t)y * (size_t)W + (size_t)x;
            depth[p] = FLT_MAX;
            shade[p] = 1;
            col[3 * p] = bg[0]; col[3 * p + 1] = bg[1]; col[3 * p + 2] = bg[2];
        }
    }

    /* seen from the top, the highest agents are the brightest */
    for (i = 0; i < a->n; i++) {
        if (a->z[i] > ztop) ztop = a->z[i];
        if (a->z[i] < zlow) zlow = a->z[i];
    }
    if (!(ztop > zlow)) zlow = ztop - 1e-30;
    /* x (and, seen from the top, y) are periodic: a sphere across an edge
       shows on both sides */
    for (o = 0; o < a->n; o++) for (i = ord[o], img = 0; img < 9; img++) {
        double xs = a->x[i] + (img % 3 - 1) * lx, ys = a->y[i] + (img / 3 - 1) * ly;
        double u = xs * scale, v, d, R = a->r[i] * scale, iR = 1 / R;
        float base[3];
        int x0, x1, y0, y1;
        if (xs + a->r[i] < 0 || xs - a->r[i] > lx) continue;
        if (view == RN_VIEW_SIDE && img / 3 != 1) continue;
        if (view == RN_VIEW_TOP && (ys + a->r[i] < 0 || ys - a->r[i] > ly)) continue;
        if (view == RN_VIEW_SIDE) { v = (hw - a->z[i]) * scale; d = a->y[i]; }
        else { v = (ly - ys) * scale; d = -a->z[i]; }
        if (a->g[i] >= 0 && a->g[i] < 8) gpresent[a->g[i]] = 1;
        rn_group_colour(a->g[i], base);
        x0 = (int)floor(u - R); x1 = (int)ceil(u + R);
        y0 = (int)floor(v - R); y1 = (int)ceil(v + R);
        if (x0 < 0) x0 = 0;
        if (y0 < 0) y0 = 0;
        if (x1 > W - 1) x1 = W - 1;
        if (y1 > Hs - 1) y1 = Hs - 1;
        if (x0 > x1 || y0 > y1) continue;   /* off the picture: no pixel */
        if (!buf->no_cull && !rn_may_show(&tl, depth, W, Hs, x0, x1, y0, y1, d - a->r[i])) continue;
        rn_tiles_touch(&tl, x0, x1, y0, y1);
        for (y = y0; y <= y1; y++) {
            for (x = x0; x <= x1; x++) {
                double dx = (x + 0.5 - u) * iR, dy = (y + 0.5 - v) * iR, q = dx * dx + dy * dy, nz, pd;
                size_t p = (size_t)y * (size_t)W + (size_t)x;
                float n[3], dif, spec, fog, c;
                /* the sphere's nearest point already behind this pixel's: so
                   is pd below (nz <= 1, so pd >= d - r in floating point
                   too), without its square root */
                if (d - a->r[i] >= depth[p]) continue;
                if (q > 1) continue;
                nz = sqrt(1 - q);
                pd = d - a->r[i] * nz;
                if (pd >= depth[p]) continue;
                depth[p] = (float)pd;
                n[0] = (float)dx; n[1] = (float)-dy; n[2] = (float)nz;
                dif = n[0] * L[0] + n[1] * L[1] + n[2] * L[2];
                if (dif < 0) dif = 0;
                spec = n[0] * Hv[0] + n[1] * Hv[1] + n[2] * Hv[2];
                if (spec > 0) {   /* spec^48 = spec^32 spec^16 by squaring (powf was a fifth of the render) */
                    float s2 = spec * spec, s4 = s2 * s2, s8 = s4 * s4, s16 = s8 * s8;
                    spec = s16 * s16 * s16;
                } else spec = 0;
                /* far spheres a little darker: depth reads at a glance */
                fog = 1.0f - 0.35f * (float)((d + (view == RN_VIEW_TOP ? dmax : 0)) / dmax);
                if (view == RN_VIEW_TOP) fog = 0.72f + 0.28f * (float)((a->z[i] - zlow) / (ztop - zlow));
                if (fog > 1) fog = 1;
                if (fog < 0.55f) fog = 0.55f;
                for (k = 0; k < 3; k++) {
                    c = base[k] * (0.22f + 0.78f * dif) * fog + 0.45f * spec;
                    col[3 * p + k] = c > 1 ? 1 : c;
                }
            }
        }
    }
    /* outlines where a nearer sphere covers a farther one (or the background) */
    for (y = 0; y < Hs; y++)
        for (x = 0; x < W; x++) {
            size_t p = (size_t)y * (size_t)W + (size_t)x;
            float dp = depth[p], m = 0;
            int q;
            static const int ox[4] = { 2, -2, 0, 0 }, oy[4] = { 0, 0, 2, -2 };
            if (dp == FLT_MAX) continue;
            for (q = 0; q < 4; q++) {
                int xx = x + ox[q], yy = y + oy[q];
                float dq;
                if (xx < 0 || yy < 0 || xx >= W || yy >= Hs) continue;
                dq = depth[(size_t)yy * (size_t)W + (size_t)xx];
                if (dq == FLT_MAX || dp - dq > 0.25e-6f) { m = 1; break; }
            }
            if (m) shade[p] = 0.55f;
        }

    /* a header band above the picture: label, legend, view and scale bar */
    fs = width >= 600 ? 2 : 1;
    hb = 13 * fs;
    cv.w = width;
    cv.h = hb + H / ss;
    if (rn_buf_reserve((void **)&buf->rgb, &buf->cap_rgb, (size_t)cv.w * (size_t)cv.h * 3, 1) < 0) return -1;
    cv.rgb = buf->rgb;
    memset(cv.rgb, 255, (size_t)cv.w * (size_t)hb * 3);
    for (y = 0; y < H / ss; y++)
        for (x = 0; x < cv.w; x++)
            for (k = 0; k < 3; k++) {
                float sum = 0;
                int sy, sx;
                for (sy = 0; sy < ss; sy++)
                    for (sx = 0; sx < ss; sx++) {
                        size_t p = (size_t)(y * ss + sy) * (size_t)W + (size_t)(x * ss + sx);
                        sum += col[3 * p + k] * shade[p];
                    }
                sum /= (float)(ss * ss);
                cv.rgb[((size_t)(y + hb) * (size_t)cv.w + (size_t)x) * 3 + (size_t)k] = (unsigned char)(sum * 255.0f + 0.5f);
            }
    {
        const float ink[3] = { 0.12f, 0.13f, 0.16f }, rule[3] = { 0.75f, 0.77f, 0.80f };
        static const char *const names[5] = { "HET", "AOB", "NOB", "EPS", "inert" };
        int xp, bar_um, bar_px, bx, g;
        char t[16];
        xp = rn_text(&cv, 4 * fs, 3 * fs, fs, label, ink) + 12 * fs;
        for (g = 0; g < 5; g++) {
            float c[3];
            if (!gpresent[g]) continue;
            rn_group_colour(g, c);
            rn_disc(&cv, xp + 3 * fs, 6 * fs, 3 * fs, c);
            xp = rn_text(&cv, xp + 8 * fs, 3 * fs, fs, names[g], ink) + 6 * fs;
        }
        bar_um = lx * 1e6 > 150 ? 20 : 10;
        bar_px = (int)(bar_um * 1e-6 * (double)width / lx + 0.5);
        snprintf(t, sizeof t, "%d um", bar_um);
        bx = cv.w - bar_px - 10 * fs - 6 * fs * 4;
        rn_rect(&cv, bx, 6 * fs, bx + bar_px, 8 * fs, ink, 1);
        rn_rect(&cv, bx, 4 * fs, bx + fs, 10 * fs, ink, 1);
        rn_rect(&cv, bx + bar_px - fs, 4 * fs, bx + bar_px, 10 * fs, ink, 1);
        rn_text(&cv, bx - ((int)strlen(t) + 1) * 6 * fs, 3 * fs, fs, t, ink);
        rn_text(&cv, cv.w - 6 * fs * 4 - 2 * fs, 3 * fs, fs, view == RN_VIEW_SIDE ? "side" : "top", ink);
        rn_rect(&cv, 0, hb - 1, cv.w, hb, rule, 1);
    }
    rc = rn_png_write(path, cv.rgb, cv.w, cv.h);
    return rc;
}

#endif /* RN_RENDER_H */
