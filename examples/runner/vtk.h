/* runner/vtk.h - files for ParaView and OVITO: agents as VTK XML PolyData
   (.vtp), voxel fields as VTK XML ImageData (.vti), the .pvd collection that
   lists every snapshot, and a LAMMPS text dump; plus the .vtp reader that
   `ibm render DIR` uses.

   All ASCII, numbers with 9 significant digits (float precision is what the
   viewers keep; the exact state is in the CSV files). Part of examples/ibm.c. */
#ifndef RN_VTK_H
#define RN_VTK_H

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <stdint.h>
#include <math.h>
#include "fmt.h"

/* Agents: points with radius, group, id, biomass and EPS mass. */
static int rn_write_vtp(const char *path, const ibm_pool *p)
{
    FILE *f = fopen(path, "w");
    rn_out *o = f ? rn_out_new(f) : NULL;
    size_t i;
    int ok;
    if (!f || !o) { if (f) fclose(f); free(o); return -1; }
    fprintf(f, "<?xml version=\"1.0\"?>\n<VTKFile type=\"PolyData\" version=\"0.1\" byte_order=\"LittleEndian\">\n"
               "<PolyData>\n<Piece NumberOfPoints=\"%zu\" NumberOfVerts=\"%zu\" NumberOfLines=\"0\" NumberOfStrips=\"0\" NumberOfPolys=\"0\">\n",
            p->count, p->count);
    fprintf(f, "<PointData Scalars=\"radius\">\n<DataArray type=\"Float64\" Name=\"radius\" format=\"ascii\">\n");
    /* the arrays through rn_out: the same characters as fprintf's %.9g, %d, %llu and %zu */
    for (i = 0; i < p->count; i++) rn_out_g9(o, p->radius[i], '\n');
    rn_out_flush(o);
    fprintf(f, "</DataArray>\n<DataArray type=\"Int32\" Name=\"group\" format=\"ascii\">\n");
    for (i = 0; i < p->count; i++) rn_out_i(o, (long long)p->group[i], '\n');
    rn_out_flush(o);
    fprintf(f, "</DataArray>\n<DataArray type=\"UInt64\" Name=\"id\" format=\"ascii\">\n");
    for (i = 0; i < p->count; i++) rn_out_u64(o, (uint64_t)p->id[i], '\n');
    rn_out_flush(o);
    fprintf(f, "</DataArray>\n<DataArray type=\"Float64\" Name=\"biomass\" format=\"ascii\">\n");
    for (i = 0; i < p->count; i++) rn_out_g9(o, p->mass[i], '\n');
    rn_out_flush(o);
    fprintf(f, "</DataArray>\n<DataArray type=\"Float64\" Name=\"eps_mass\" format=\"ascii\">\n");
    for (i = 0; i < p->count; i++) rn_out_g9(o, p->eps_mass[i], '\n');
    rn_out_flush(o);
    fprintf(f, "</DataArray>\n</PointData>\n<Points>\n<DataArray type=\"Float64\" NumberOfComponents=\"3\" format=\"ascii\">\n");
    for (i = 0; i < p->count; i++) { rn_out_g9(o, p->x[i], ' '); rn_out_g9(o, p->y[i], ' '); rn_out_g9(o, p->z[i], '\n'); }
    rn_out_flush(o);
    fprintf(f, "</DataArray>\n</Points>\n<Verts>\n<DataArray type=\"Int64\" Name=\"connectivity\" format=\"ascii\">\n");
    for (i = 0; i < p->count; i++) rn_out_u64(o, (uint64_t)i, '\n');
    rn_out_flush(o);
    fprintf(f, "</DataArray>\n<DataArray type=\"Int64\" Name=\"offsets\" format=\"ascii\">\n");
    for (i = 0; i < p->count; i++) rn_out_u64(o, (uint64_t)i + 1, '\n');
    rn_out_flush(o);
    fprintf(f, "</DataArray>\n</Verts>\n</Piece>\n</PolyData>\n</VTKFile>\n");
    ok = !ferror(f) && !o->fail;
    free(o);
    if (fclose(f) != 0) ok = 0;
    return ok ? 0 : -1;
}

/* Voxel fields (cell data) of an nx x ny x nz grid of side h from the origin.
   field[k] holds nx*ny*nz values, x fastest. */
static int rn_write_vti(const char *path, int nx, int ny, int nz, double h, int nfields,
                        const char *const *names, const double *const *field)
{
    FILE *f = fopen(path, "w");
    rn_out *o = f ? rn_out_new(f) : NULL;
    size_t n = (size_t)nx * (size_t)ny * (size_t)nz, i;
    int k, ok;
    if (!f || !o) { if (f) fclose(f); free(o); return -1; }
    fprintf(f, "<?xml version=\"1.0\"?>\n<VTKFile type=\"ImageData\" version=\"0.1\" byte_order=\"LittleEndian\">\n"
               "<ImageData WholeExtent=\"0 %d 0 %d 0 %d\" Origin=\"0 0 0\" Spacing=\"%.9g %.9g %.9g\">\n"
               "<Piece Extent=\"0 %d 0 %d 0 %d\">\n<CellData>\n", nx, ny, nz, h, h, h, nx, ny, nz);
    for (k = 0; k < nfields; k++) {
        fprintf(f, "<DataArray type=\"Float64\" Name=\"%s\" format=\"ascii\">\n", names[k]);
        for (i = 0; i < n; i++) rn_out_g9(o, field[k][i], (i % 8 == 7 || i + 1 == n) ? '\n' : ' ');
        rn_out_flush(o);
        fprintf(f, "</DataArray>\n");
    }
    fprintf(f, "</CellData>\n</Piece>\n</ImageData>\n</VTKFile>\n");
    ok = !ferror(f) && !o->fail;
    free(o);
    if (fclose(f) != 0) ok = 0;
    return ok ? 0 : -1;
}

/* The collection: part 0 agents, part 1 fields, one entry per snapshot. */
typedef struct rn_pvd_entry { double time; char vtp[64], vti[64]; } rn_pvd_entry;

static int rn_write_pvd(const char *path, const rn_pvd_entry *e, size_t n)
{
    FILE *f = fopen(path, "w");
    size_t i;
    int ok;
    if (!f) return -1;
    fprintf(f, "<?xml version=\"1.0\"?>\n<VTKFile type=\"Collection\" version=\"0.1\" byte_order=\"LittleEndian\">\n<Collection>\n");
    for (i = 0; i < n; i++) {
        if (e[i].vtp[0]) fprintf(f, "<DataSet timestep=\"%.9g\" group=\"\" part=\"0\" file=\"%s\"/>\n", e[i].time, e[i].vtp);
        if (e[i].vti[0]) fprintf(f, "<DataSet timestep=\"%.9g\" group=\"\" part=\"1\" file=\"%s\"/>\n", e[i].time, e[i].vti);
    }
    fprintf(f, "</Collection>\n</VTKFile>\n");
    ok = !ferror(f);
    if (fclose(f) != 0) ok = 0;
    return ok ? 0 : -1;
}

/* One frame of a LAMMPS text dump (appended): id type x y z radius, with
   type = group + 1 (LAMMPS types start at 1). */
static int rn_write_dump(const char *path, const ibm_pool *p, uint64_t step, double lx, double ly, double lz, int open_x)
{
    FILE *f = fopen(path, "a");
    rn_out *o = f ? rn_out_new(f) : NULL;
    size_t i;
    int ok;
    if (!f || !o) { if (f) fclose(f); free(o); return -1; }
    fprintf(f, "ITEM: TIMESTEP\n%llu\nITEM: NUMBER OF ATOMS\n%zu\nITEM: BOX BOUNDS %s pp ff\n%.9g %.9g\n%.9g %.9g\n%.9g %.9g\n"
               "ITEM: ATOMS id type x y z radius\n", (unsigned long long)step, p->count, open_x ? "ff" : "pp", 0.0, lx, 0.0, ly, 0.0, lz);
    for (i = 0; i < p->count; i++) {
        rn_out_u64(o, (uint64_t)p->id[i], ' ');
        rn_out_i(o, (long long)p->group[i] + 1, ' ');
        rn_out_g9(o, p->x[i], ' '); rn_out_g9(o, p->y[i], ' '); rn_out_g9(o, p->z[i], ' ');
        rn_out_g9(o, p->radius[i], '\n');
    }
    rn_out_flush(o);
    ok = !ferror(f) && !o->fail;
    free(o);
    if (fclose(f) != 0) ok = 0;
    return ok ? 0 : -1;
}

/* ---- reading back (render DIR) ------------------------------------------ */

static char *rn_slurp(const char *path, size_t *len)
{
    FILE *f = fopen(path, "rb");
    char *buf;
    long n;
    if (!f) return NULL;
    if (fseek(f, 0, SEEK_END) != 0 || (n = ftell(f)) < 0 || fseek(f, 0, SEEK_SET) != 0) { fclose(f); return NULL; }
    buf = (char *)malloc((size_t)n + 1);
    if (buf && fread(buf, 1, (size_t)n, f) != (size_t)n) { free(buf); buf = NULL; }
    fclose(f);
    if (buf) { buf[n] = '\0'; if (len) *len = (size_t)n; }
    return buf;
}

/* The numbers of the DataArray named `name` (or the first one after
   `<Points>` when name is NULL): count values into out (malloc'd). */
static double *rn_vtk_array(const char *doc, const char *name, size_t count)
{
    const char *p;
    double *out;
    size_t i;
    if (name) {
        char pat[96];
        snprintf(pat, sizeof pat, "Name=\"%s\"", name);
        p = strstr(doc, pat);
    } else {
        p = strstr(doc, "<Points>");
        if (p) p = strstr(p, "<DataArray");
    }
    if (!p || !(p = strchr(p, '>'))) return NULL;
    p++;
    out = (double *)malloc(sizeof(double) * (count ? count : 1));
    if (!out) return NULL;
    for (i = 0; i < count; i++) {
        char *end;
        out[i] = strtod(p, &end);
        if (end == p) { free(out); return NULL; }
        p = end;
    }
    return out;
}

typedef struct rn_loaded {
    size_t n;
    double *x, *y, *z, *r;
    int32_t *g;
} rn_loaded;

static void rn_loaded_free(rn_loaded *l)
{
    free(l->x); free(l->y); free(l->z); free(l->r); free(l->g);
    memset(l, 0, sizeof *l);
}

/* An agents .vtp written by rn_write_vtp, for `ibm render`. -1 if it does
   not parse; -2 if a value cannot be drawn (why: the point, the quantity
   and the value): a position or radius that is not finite, a radius not
   above 0, a group that is not an integer. */
static int rn_read_vtp(const char *path, rn_loaded *out, char *why, size_t whylen)
{
    size_t len, i;
    char *doc = rn_slurp(path, &len);
    const char *np;
    double *pts, *g;
    memset(out, 0, sizeof *out);
    if (!doc) return -1;
    np = strstr(doc, "NumberOfPoints=\"");
    if (!np) { free(doc); return -1; }
    out->n = (size_t)strtoull(np + 16, NULL, 10);
    pts = rn_vtk_array(doc, NULL, 3 * out->n);
    out->r = rn_vtk_array(doc, "radius", out->n);
    g = rn_vtk_array(doc, "group", out->n);
    free(doc);
    out->x = (double *)malloc(sizeof(double) * (out->n ? out->n : 1));
    out->y = (double *)malloc(sizeof(double) * (out->n ? out->n : 1));
    out->z = (double *)malloc(sizeof(double) * (out->n ? out->n : 1));
    out->g = (int32_t *)malloc(sizeof(int32_t) * (out->n ? out->n : 1));
    if (!pts || !g || !out->r || !out->x || !out->y || !out->z || !out->g) {
        free(pts); free(g); rn_loaded_free(out);
        return -1;
    }
    for (i = 0; i < out->n; i++) {
        static const char *const axis[3] = { "x", "y", "z" };
        int c;
        for (c = 0; c < 3; c++)
            if (!isfinite(pts[3 * i + (size_t)c])) {
                snprintf(why, whylen, "point %zu: %s = %g is not finite", i, axis[c], pts[3 * i + (size_t)c]);
                goto bad;
            }
        if (!(out->r[i] > 0) || !isfinite(out->r[i])) {
            snprintf(why, whylen, "point %zu: radius = %g; allowed: finite and > 0", i, out->r[i]);
            goto bad;
        }
        if (!(g[i] == floor(g[i]) && fabs(g[i]) <= 2147483647.0)) {
            snprintf(why, whylen, "point %zu: group = %g; allowed: an integer", i, g[i]);
            goto bad;
        }
        out->x[i] = pts[3 * i]; out->y[i] = pts[3 * i + 1]; out->z[i] = pts[3 * i + 2];
        out->g[i] = (int32_t)g[i];
    }
    free(pts); free(g);
    return 0;
bad:
    free(pts); free(g); rn_loaded_free(out);
    return -2;
}

#endif /* RN_VTK_H */
