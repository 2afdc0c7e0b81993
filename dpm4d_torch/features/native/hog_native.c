/* Feature-pyramid hot loops as a small C kernel for CPU tensors (dpm4d_torch.features.native).
 *
 * The pyramid's loops, each the tensor code's float operations in the tensor code's order
 * (compiled without fast-math and with -ffp-contract=off: every product and sum is one
 * IEEE rounding, as in the tensor ops), so the results are the tensor code's bit for bit:
 *
 * - rs_separable: the exact separable resampling (resize or reduce) of P planes, the rows
 *   pass then the columns pass; output d of a pass is ((s[i0]*w0 + s[i1]*w1) + ...) over its
 *   terms start[d] .. start[d+1]-1, in order (features/resample.py gives the terms).
 * - hog_band_rgb / hog_band_depth: for canvas-interior rows r0 .. r1-1 of a pyramid canvas,
 *   the centred-difference gradients (strongest of C channels, strict first-wins; or the
 *   masked depth gradients), the orientation bin by the reference's literal scan over the
 *   4-decimal unit vectors (strict comparisons; features/atlas.py's bins equal it) and the
 *   magnitude: float32 sqrt(dx*dx + dy*dy) rounded once (as torch's float64 -> float32 sqrt),
 *   or the float64 square for the caller to take torch's sqrt of (torch's float64 sqrt is not
 *   always the correctly rounded one that C's is).
 * - votes_*, fill_holes, hog_energy_* / hog_normalise_* / hog_features_*: the bilinear votes,
 *   the depth hole filling and the block normalisation (see each below).
 *
 * The loops over a row are plain array loops so that the compiler vectorises them.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>

static const double UU[9] = {1.0000, 0.9397, 0.7660, 0.5000, 0.1736, -0.1736, -0.5000, -0.7660, -0.9397};
static const double VV[9] = {0.0000, 0.3420, 0.6428, 0.8660, 0.9848, 0.9848, 0.8660, 0.6428, 0.3420};

/* The rows pass, then the columns pass on its result, RS_BLOCK output rows at a time: the
   block's intermediate rows (L columns each) stay in cache-resident buffers instead of a whole
   intermediate image, transposed so that the columns pass runs over the block's rows as vectors
   (a last partial block row by row). The same products and sums in the same order for every
   output. Rows of src: rstart / ridx / rw (Dr outputs), columns of the intermediate: cstart /
   cidx / cw (Dc outputs). */
#define RS_BLOCK 8
static void rs_row(const double *src, int64_t src_rs, int64_t L, int64_t d, const int64_t *start, const int64_t *idx,
                   const double *w, double *row) {
    int64_t t = start[d], t1 = start[d + 1];
    const double *s = src + idx[t] * src_rs;
    const double w0 = w[t];
    for (int64_t x = 0; x < L; x++) row[x] = s[x] * w0;
    for (t = t + 1; t < t1; t++) {
        const double *st = src + idx[t] * src_rs;
        const double wt = w[t];
        for (int64_t x = 0; x < L; x++) row[x] = row[x] + st[x] * wt;
    }
}

int rs_separable(const double *src, int64_t P, int64_t src_ps, int64_t src_rs, int64_t L, double *dst, int64_t dst_ps,
                 int64_t dst_rs, int64_t Dr, const int64_t *rstart, const int64_t *ridx, const double *rw, int64_t Dc,
                 const int64_t *cstart, const int64_t *cidx, const double *cw) {
    double *rows = (double *)malloc(sizeof(double) * (size_t)(RS_BLOCK * (2 * L + Dc)));
    if (!rows) return 1;
    double *tb = rows + RS_BLOCK * L, *ob = tb + RS_BLOCK * L;
    for (int64_t p = 0; p < P; p++) {
        const double *sp = src + p * src_ps;
        int64_t d0 = 0;
        for (; d0 + RS_BLOCK <= Dr; d0 += RS_BLOCK) {
            for (int i = 0; i < RS_BLOCK; i++) rs_row(sp, src_rs, L, d0 + i, rstart, ridx, rw, rows + i * L);
            for (int64_t x = 0; x < L; x++)
                for (int i = 0; i < RS_BLOCK; i++) tb[x * RS_BLOCK + i] = rows[i * L + x];
            for (int64_t e = 0; e < Dc; e++) {
                int64_t u = cstart[e], u1 = cstart[e + 1];
                double acc[RS_BLOCK];
                const double *c0 = tb + cidx[u] * RS_BLOCK, w0 = cw[u];
                for (int i = 0; i < RS_BLOCK; i++) acc[i] = c0[i] * w0;
                for (u = u + 1; u < u1; u++) {
                    const double *cu = tb + cidx[u] * RS_BLOCK, wu = cw[u];
                    for (int i = 0; i < RS_BLOCK; i++) acc[i] = acc[i] + cu[i] * wu;
                }
                for (int i = 0; i < RS_BLOCK; i++) ob[e * RS_BLOCK + i] = acc[i];
            }
            double *o = dst + p * dst_ps + d0 * dst_rs;
            for (int i = 0; i < RS_BLOCK; i++)
                for (int64_t e = 0; e < Dc; e++) o[i * dst_rs + e] = ob[e * RS_BLOCK + i];
        }
        for (; d0 < Dr; d0++) {
            rs_row(sp, src_rs, L, d0, rstart, ridx, rw, rows);
            double *o = dst + p * dst_ps + d0 * dst_rs;
            for (int64_t e = 0; e < Dc; e++) {
                int64_t u = cstart[e], u1 = cstart[e + 1];
                double acc = rows[cidx[u]] * cw[u];
                for (u = u + 1; u < u1; u++) acc = acc + rows[cidx[u]] * cw[u];
                o[e] = acc;
            }
        }
    }
    free(rows);
    return 0;
}

/* The literal scan on a row of gradients: bins (0..17) of n pixels (the 9 unit vectors unrolled
   pixel by pixel, the running best in registers: vectorised over the pixels). */
static void scan_row(const double *gx, const double *gy, int32_t *o, int64_t n) {
    for (int64_t j = 0; j < n; j++) {
        const double x = gx[j], y = gy[j];
        double b = 0.0;
        int32_t bin = 0;
#pragma GCC unroll 9
        for (int k = 0; k < 9; k++) {
            double dot = x * UU[k] + y * VV[k];
            int pos = dot > b, neg = -dot > b;
            bin = pos ? k : (neg ? k + 9 : bin);
            b = pos ? dot : (neg ? -dot : b);
        }
        o[j] = bin;
    }
}

/* bins, and either m2 itself (m2out, float64) or sqrt(m2) rounded to float32 (mag32): torch's
   float64 -> float32 sqrt is the correctly rounded sqrt rounded once (its float64 -> float64
   sqrt is not always the correctly rounded one, so float64 magnitudes are left to torch). */
static void write_row(const int32_t *o, const double *m2, int64_t n, uint8_t *bins, double *m2out, float *mag32) {
    for (int64_t j = 0; j < n; j++) bins[j] = (uint8_t)o[j];
    if (mag32) {
        for (int64_t j = 0; j < n; j++) mag32[j] = (float)sqrt(m2[j]);
    } else {
        for (int64_t j = 0; j < n; j++) m2out[j] = m2[j];
    }
}

/* The row buffers of a band kernel: a row's gradients and squared magnitudes (n pixels each),
   and its bins. */
typedef struct {
    double *buf, *gx, *gy, *m2;
    int32_t *o;
} band_rows;

static int band_rows_alloc(band_rows *w, int64_t n) {
    w->buf = (double *)malloc(sizeof(double) * 3 * n);
    w->o = (int32_t *)malloc(sizeof(int32_t) * n);
    if (!w->buf || !w->o) {
        free(w->buf);
        free(w->o);
        return 1;
    }
    w->gx = w->buf, w->gy = w->buf + n, w->m2 = w->buf + 2 * n;
    return 0;
}

static void band_rows_free(band_rows *w) {
    free(w->buf);
    free(w->o);
}

/* Interior row i of image b from the gradients in w: its bins and magnitudes (outputs
   (B, CH-2, n), see write_row). */
static void band_row_out(band_rows *w, int64_t n, int64_t b, int64_t i, int64_t CH, uint8_t *bins, double *m2out,
                         float *mag32) {
    scan_row(w->gx, w->gy, w->o, n);
    const int64_t off = (b * (CH - 2) + i) * n;
    write_row(w->o, w->m2, n, bins + off, m2out ? m2out + off : 0, mag32 ? mag32 + off : 0);
}

/* img: (B, C, CH, CW) float64, rows contiguous, batch / channel strides sB, sC (elements).
   Outputs bins (B, CH-2, CW-2) uint8 and either the squared magnitudes m2out (float64; the
   caller takes torch's sqrt) or the float32 magnitudes mag32 (the other pointer NULL), same
   shape, contiguous; rows r0 .. r1-1 of the interior (canvas rows r+1). */
int hog_band_rgb(const double *img, int64_t B, int64_t C, int64_t sB, int64_t sC, int64_t CH, int64_t CW, int64_t r0,
                 int64_t r1, uint8_t *bins, double *m2out, float *mag32) {
    const int64_t n = CW - 2;
    band_rows w;
    if (band_rows_alloc(&w, n)) return 1;
    double *gx = w.gx, *gy = w.gy, *m2 = w.m2;
    for (int64_t b = 0; b < B; b++) {
        for (int64_t i = r0; i < r1; i++) {
            for (int64_t c = 0; c < C; c++) {
                const double *base = img + b * sB + c * sC;
                const double *mid = base + (i + 1) * CW, *up = base + i * CW, *dn = base + (i + 2) * CW;
                if (c == 0) {
                    for (int64_t j = 0; j < n; j++) {
                        double dx = mid[j + 2] - mid[j], dy = dn[j + 1] - up[j + 1];
                        gx[j] = dx;
                        gy[j] = dy;
                        m2[j] = dx * dx + dy * dy;
                    }
                } else {
                    for (int64_t j = 0; j < n; j++) {
                        double dx = mid[j + 2] - mid[j], dy = dn[j + 1] - up[j + 1];
                        double v = dx * dx + dy * dy;
                        int take = v > m2[j];
                        gx[j] = take ? dx : gx[j];
                        gy[j] = take ? dy : gy[j];
                        m2[j] = take ? v : m2[j];
                    }
                }
            }
            band_row_out(&w, n, b, i, CH, bins, m2out, mag32);
        }
    }
    band_rows_free(&w);
    return 0;
}

/* Depth: filled (B, 1, CH, CW) float64 mm (0 = missing), rows contiguous, batch stride sB; gradients of scale*filled,
   dx zeroed where a horizontal neighbour is missing, dy where a vertical one is (a product with
   the 0/1 mask, as the tensor code). Outputs as hog_band_rgb. */
int hog_band_depth(const double *filled, int64_t B, int64_t sB, int64_t CH, int64_t CW, double scale, int64_t r0,
                   int64_t r1, uint8_t *bins, double *m2out, float *mag32) {
    const int64_t n = CW - 2;
    band_rows w;
    if (band_rows_alloc(&w, n)) return 1;
    double *gx = w.gx, *gy = w.gy, *m2 = w.m2;
    for (int64_t b = 0; b < B; b++) {
        const double *base = filled + b * sB;
        for (int64_t i = r0; i < r1; i++) {
            const double *mid = base + (i + 1) * CW, *up = base + i * CW, *dn = base + (i + 2) * CW;
            for (int64_t j = 0; j < n; j++) {
                double dx = mid[j + 2] * scale - mid[j] * scale, dy = dn[j + 1] * scale - up[j + 1] * scale;
                double okx = (double)(mid[j] > 0.0) * (double)(mid[j + 2] > 0.0);
                double oky = (double)(up[j + 1] > 0.0) * (double)(dn[j + 1] > 0.0);
                dx = dx * okx;
                dy = dy * oky;
                gx[j] = dx;
                gy[j] = dy;
                m2[j] = dx * dx + dy * dy;
            }
            band_row_out(&w, n, b, i, CH, bins, m2out, mag32);
        }
    }
    band_rows_free(&w);
    return 0;
}

/* Bilinear votes (atlas._votes_and_features): for each corner k (offsets offs[k] in the flat
   histogram), batch row b and pixel p in raster order,
       hist[b*18*ncell + offs[k] + base[p] + ncell*bins[b, p]] += mag[b, p] * w[k, p]
   with the product rounded to the dtype first (the tensor code's products, then its
   scatter_add in the same order). */
#define VOTES(T, SUF)                                                                                            \
    int votes_##SUF(const uint8_t *bins, const T *mag, int64_t B, int64_t N, const int64_t *base, const T *w,     \
                    const int64_t *offs, int64_t ncell, T *hist) {                                               \
        for (int k = 0; k < 4; k++) {                                                                          \
            const T *wk = w + k * N;                                                                             \
            int64_t b = 0;                                                                                       \
            /* two batch rows side by side: their histograms are disjoint, so their chains of additions   */  \
            /* (each cell's in raster order, as before) overlap in time                                    */  \
            for (; b + 1 < B; b += 2) {                                                                          \
                T *h0 = hist + b * 18 * ncell + offs[k], *h1 = h0 + 18 * ncell;                                  \
                const uint8_t *o0 = bins + b * N, *o1 = o0 + N;                                                  \
                const T *m0 = mag + b * N, *m1 = m0 + N;                                                         \
                for (int64_t p = 0; p < N; p++) {                                                              \
                    T v0 = m0[p] * wk[p], v1 = m1[p] * wk[p];                                                    \
                    int64_t i0 = base[p] + ncell * (int64_t)o0[p], i1 = base[p] + ncell * (int64_t)o1[p];        \
                    h0[i0] = h0[i0] + v0;                                                                        \
                    h1[i1] = h1[i1] + v1;                                                                        \
                }                                                                                                \
            }                                                                                                    \
            for (; b < B; b++) {                                                                               \
                T *h = hist + b * 18 * ncell + offs[k];                                                          \
                const uint8_t *ob = bins + b * N;                                                                \
                const T *mg = mag + b * N;                                                                       \
                for (int64_t p = 0; p < N; p++) {                                                              \
                    T v = mg[p] * wk[p];                                                                         \
                    int64_t i = base[p] + ncell * (int64_t)ob[p];                                                \
                    h[i] = h[i] + v;                                                                             \
                }                                                                                                \
            }                                                                                                    \
        }                                                                                                        \
        return 0;                                                                                                \
    }
VOTES(float, f32)
VOTES(double, f64)

/* rc[r, x] = the valid (non-zero) pixels among v[r, x - half .. x + half] (inside the row),
   for rows r of width W: a running count */
static void valid_row_counts(const double *v, int64_t rows, int64_t W, int64_t half, int32_t *rc) {
    for (int64_t r = 0; r < rows; r++) {
        const double *vr = v + r * W;
        int32_t *cr = rc + r * W, c = 0;
        for (int64_t x = 0; x < half && x < W; x++) c += vr[x] != 0.0;
        for (int64_t x = 0; x < W; x++) {
            if (x + half < W) c += vr[x + half] != 0.0;
            cr[x] = c;
            if (x - half >= 0) c -= vr[x - half] != 0.0;
        }
    }
}

/* Depth hole filling (depth._fill_holes): d (B, H, W) = depth * valid, v (B, H, W) = valid (0/1),
   both float64, contiguous, updated in place. Each round, every missing pixel whose
   (2r+1)^2 window (zero outside the image) holds a valid one takes num / den, the window
   sums of d and v, each summed as the tensor code does: per window row the columns in
   order (p0 + p1) + p2 ..., then the rows in order; all from the round's starting state.
   Most of a masked background never takes a value: holes farther than iterations * radius
   from every valid pixel are left out at the start, and in each round a hole whose window
   holds no valid pixel (an integer count: row counts, then the k rows) skips the float sums. */
int fill_holes(double *d, double *v, int64_t B, int64_t H, int64_t W, int64_t iterations, int64_t radius) {
    const int64_t N = B * H * W, k = 2 * radius + 1;
    int64_t n = 0;
    for (int64_t i = 0; i < N; i++) n += v[i] == 0.0;
    if (n == 0) return 0;
    int64_t *holes = (int64_t *)malloc(sizeof(int64_t) * n);
    double *q = (double *)malloc(sizeof(double) * n);
    uint8_t *grow = (uint8_t *)malloc(n);
    int32_t *rc = (int32_t *)malloc(sizeof(int32_t) * (size_t)N); /* valid pixels of each row window */
    if (!holes || !q || !grow || !rc) {
        free(holes);
        free(q);
        free(grow);
        free(rc);
        return 1;
    }
    /* A hole farther than iterations * radius (Chebyshev) from every valid pixel can never
       take a value: leave it out from the start (running counts of valid pixels over rows,
       then columns, of windows of that half-size). */
    const int64_t reach = iterations * radius;
    valid_row_counts(v, B * H, W, reach, rc);
    n = 0;
    for (int64_t b = 0; b < B; b++) {
        const int32_t *cb = rc + b * H * W;
        for (int64_t x = 0; x < W; x++) {
            int32_t c = 0;
            for (int64_t y = 0; y < reach && y < H; y++) c += cb[y * W + x];
            for (int64_t y = 0; y < H; y++) {
                if (y + reach < H) c += cb[(y + reach) * W + x];
                const int64_t i = (b * H + y) * W + x;
                if (v[i] == 0.0 && c > 0) holes[n++] = i;
                if (y - reach >= 0) c -= cb[(y - reach) * W + x];
            }
        }
    }
    /* (column by column: the order is irrelevant, every round reads its starting state) */
    for (int64_t it = 0; it < iterations && n > 0; it++) {
        int any = 0;
        valid_row_counts(v, B * H, W, radius, rc);
        for (int64_t h = 0; h < n; h++) {
            const int64_t i = holes[h], b = i / (H * W), y = (i / W) % H, x = i % W;
            int32_t cnt = 0;
            for (int64_t yy = y - radius; yy <= y + radius; yy++)
                if (yy >= 0 && yy < H) cnt += rc[(b * H + yy) * W + x];
            if (cnt == 0) {
                grow[h] = 0;
                q[h] = 0.0;
                continue;
            }
            const double *db = d + b * H * W, *vb = v + b * H * W;
            double tn = 0.0, td = 0.0;
            for (int64_t oy = 0; oy < k; oy++) {
                const int64_t yy = y - radius + oy;
                double rn = 0.0, rd = 0.0;
                for (int64_t ox = 0; ox < k; ox++) {
                    const int64_t xx = x - radius + ox;
                    const int in = yy >= 0 && yy < H && xx >= 0 && xx < W;
                    const double pd = in ? db[yy * W + xx] : 0.0, pv = in ? vb[yy * W + xx] : 0.0;
                    if (ox == 0) {
                        rn = pd;
                        rd = pv;
                    } else {
                        rn = rn + pd;
                        rd = rd + pv;
                    }
                }
                if (oy == 0) {
                    tn = rn;
                    td = rd;
                } else {
                    tn = tn + rn;
                    td = td + rd;
                }
            }
            grow[h] = td > 0.0;
            q[h] = grow[h] ? tn / td : 0.0;
            any |= grow[h];
        }
        if (!any) break;
        int64_t m = 0;
        for (int64_t h = 0; h < n; h++) {
            if (grow[h]) {
                d[holes[h]] = q[h];
                v[holes[h]] = 1.0;
            } else {
                holes[m++] = holes[h];
            }
        }
        n = m;
    }
    free(holes);
    free(q);
    free(grow);
    free(rc);
    return 0;
}

/* Block normalisation (atlas.normalise) in two steps around torch's 1/sqrt: hog_energy gives the
   2x2 block sums of the cell energies, hog_normalise the 32 features from them.

   The sums over orientations reproduce torch's single-threaded CPU sum over dim 1 of a
   contiguous (B, K, N) tensor (K = 9 or 18 rows, N = hc*wc or oh*ow columns of a plane;
   aten/src/ATen/native/cpu/SumKernel.cpp, cascade_sum): the first `seq` columns (whole blocks
   of 4 vectors of V lanes, or of 4 scalars where N < V) add the rows in multi_row_sum's order
   (sequentially in 16-row levels: x0 + ... + x8; (x16 + x17) + (x0 + ... + x15)), the others
   in row_sum's 4-way interleaved order (partial sums of rows k, k+4, ..., the leftover rows
   added to the first, then the four partials in order). */
static int64_t torch_seq_columns(int64_t N, int64_t V) {
    return N >= V ? N / (4 * V) * (4 * V) : N / 4 * 4;
}

#define NORMALISE(T, SUF)                                                                                        \
    /* x: K rows of n columns (row stride rs); dst[c] = torch's sum over the rows of column c, in the           \
       sequential order for c < seq, the interleaved one after (K = 9 or 18). */                               \
    static void torch_rows_sum_##SUF(const T *x, int64_t rs, int K, int64_t n, int64_t seq, T *dst) {           \
        if (seq > n) seq = n;                                                                                    \
        /* row by row over the columns (vectorised); the interleaved tail is at most 4 vectors a plane */     \
        for (int64_t c = 0; c < seq; c++) dst[c] = x[c];                                                        \
        for (int k = 1; k < (K < 16 ? K : 16); k++) {                                                           \
            const T *xk = x + k * rs;                                                                            \
            for (int64_t c = 0; c < seq; c++) dst[c] = dst[c] + xk[c];                                           \
        }                                                                                                        \
        if (K == 18) {                                                                                           \
            const T *x16 = x + 16 * rs, *x17 = x + 17 * rs;                                                      \
            for (int64_t c = 0; c < seq; c++) dst[c] = (x16[c] + x17[c]) + dst[c];                               \
        }                                                                                                        \
        const int full = K / 4 * 4;                                                                              \
        for (int64_t c = seq; c < n; c++) {                                                                      \
            T p[4];                                                                                              \
            for (int k = 0; k < 4; k++) {                                                                        \
                p[k] = x[k * rs + c];                                                                            \
                for (int i = k + 4; i < full; i += 4) p[k] = p[k] + x[i * rs + c];                               \
            }                                                                                                    \
            for (int i = full; i < K; i++) p[0] = p[0] + x[i * rs + c];                                          \
            dst[c] = ((p[0] + p[1]) + p[2]) + p[3];                                                              \
        }                                                                                                        \
    }                                                                                                            \
                                                                                                                 \
    /* hist (B, 18, hc, wc) contiguous -> blk (B, hc-1, wc-1): blk = ((E[r,c] + E[r+1,c]) + E[r,c+1]) +        \
       E[r+1,c+1], E = sum_o (h_o + h_{o+9})^2 (torch's order, see above; V: torch's lanes for T). */           \
    int hog_energy_##SUF(const T *hist, int64_t B, int64_t hc, int64_t wc, int64_t V, T *blk) {                 \
        const int64_t N = hc * wc, seq = torch_seq_columns(N, V);                                                \
        T *sq = (T *)malloc(sizeof(T) * 9 * wc), *e = (T *)malloc(sizeof(T) * N);                               \
        if (!sq || !e) {                                                                                         \
            free(sq);                                                                                            \
            free(e);                                                                                             \
            return 1;                                                                                            \
        }                                                                                                        \
        for (int64_t b = 0; b < B; b++) {                                                                        \
            const T *h = hist + b * 18 * N;                                                                      \
            for (int64_t r = 0; r < hc; r++) {                                                                   \
                for (int o = 0; o < 9; o++) {                                                                    \
                    const T *h0 = h + o * N + r * wc, *h1 = h + (o + 9) * N + r * wc;                            \
                    T *q = sq + o * wc;                                                                          \
                    for (int64_t c = 0; c < wc; c++) {                                                           \
                        T s = h0[c] + h1[c];                                                                     \
                        q[c] = s * s;                                                                            \
                    }                                                                                            \
                }                                                                                                \
                int64_t s0 = seq - r * wc;                                                                       \
                torch_rows_sum_##SUF(sq, wc, 9, wc, s0 < 0 ? 0 : s0, e + r * wc);                                \
            }                                                                                                    \
            T *o = blk + b * (hc - 1) * (wc - 1);                                                                \
            for (int64_t r = 0; r + 1 < hc; r++) {                                                               \
                const T *e0 = e + r * wc, *e1 = e0 + wc;                                                         \
                T *orow = o + r * (wc - 1);                                                                      \
                for (int64_t c = 0; c + 1 < wc; c++) orow[c] = ((e0[c] + e1[c]) + e0[c + 1]) + e1[c + 1];        \
            }                                                                                                    \
        }                                                                                                        \
        free(sq);                                                                                                \
        free(e);                                                                                                 \
        return 0;                                                                                                \
    }                                                                                                            \
                                                                                                                 \
    /* The 32 features of output cells (fr, fc0 .. fc0+n-1) of one image (h: its (18, hc, wc) histogram,         \
       nb: its (hc-1, wc-1) normalisers) into dst[ch * cs + c]: atlas.normalise's products, clamps and sums      \
       in its order (normaliser j = 0..3 of output cell (r, c) is nrm[r+1, c+1], nrm[r, c+1], nrm[r+1, c],       \
       nrm[r, c]; sensitive and insensitive ((t0 + t1) + t2) + t3, then * 0.5; texture j: torch's sum over       \
       the 18 clamped products, sequential for the first s0 cells, * 0.2357). t: 18 * n scratch. */              \
    static void normalise_span_##SUF(const T *h, const T *nb, int64_t hc, int64_t wc, int64_t fr, int64_t fc0,      \
                                     int64_t n, int64_t s0, T *t, T *dst, int64_t cs) {                           \
        const int64_t N = hc * wc;                                                                               \
        const T cap = (T)0.2, half = (T)0.5, tex = (T)0.2357;                                                    \
        for (int j = 0; j < 4; j++) {                                                                            \
            const T *nr = nb + (fr + (j == 0 || j == 2)) * (wc - 1) + fc0 + (j < 2);                             \
            for (int o = 0; o < 18; o++) {                                                                       \
                const T *hr = h + o * N + (fr + 1) * wc + fc0 + 1;                                               \
                T *tr = t + o * n, *d = dst + o * cs;                                                            \
                if (j == 0) {                                                                                    \
                    for (int64_t c = 0; c < n; c++) {                                                            \
                        T v = hr[c] * nr[c];                                                                     \
                        v = v > cap ? cap : v;                                                                   \
                        tr[c] = v;                                                                               \
                        d[c] = v;                                                                                \
                    }                                                                                            \
                } else {                                                                                         \
                    for (int64_t c = 0; c < n; c++) {                                                            \
                        T v = hr[c] * nr[c];                                                                     \
                        v = v > cap ? cap : v;                                                                   \
                        tr[c] = v;                                                                               \
                        d[c] = d[c] + v;                                                                         \
                    }                                                                                            \
                }                                                                                                \
            }                                                                                                    \
            for (int o = 0; o < 9; o++) {                                                                        \
                const T *h0 = h + o * N + (fr + 1) * wc + fc0 + 1, *h1 = h0 + 9 * N;                             \
                T *d = dst + (18 + o) * cs;                                                                      \
                if (j == 0) {                                                                                    \
                    for (int64_t c = 0; c < n; c++) {                                                            \
                        T v = (h0[c] + h1[c]) * nr[c];                                                           \
                        d[c] = v > cap ? cap : v;                                                                \
                    }                                                                                            \
                } else {                                                                                         \
                    for (int64_t c = 0; c < n; c++) {                                                            \
                        T v = (h0[c] + h1[c]) * nr[c];                                                           \
                        d[c] = d[c] + (v > cap ? cap : v);                                                       \
                    }                                                                                            \
                }                                                                                                \
            }                                                                                                    \
            torch_rows_sum_##SUF(t, n, 18, n, s0 < 0 ? 0 : s0, dst + (27 + j) * cs);                             \
        }                                                                                                        \
        for (int o = 0; o < 27; o++) {                                                                           \
            T *d = dst + o * cs;                                                                                 \
            for (int64_t c = 0; c < n; c++) d[c] = d[c] * half;                                                  \
        }                                                                                                        \
        for (int o = 27; o < 31; o++) {                                                                          \
            T *d = dst + o * cs;                                                                                 \
            for (int64_t c = 0; c < n; c++) d[c] = d[c] * tex;                                                   \
        }                                                                                                        \
        for (int64_t c = 0; c < n; c++) dst[31 * cs + c] = 0;                                                    \
    }                                                                                                            \
                                                                                                                 \
    /* hist (B, 18, hc, wc), nrm (B, hc-1, wc-1) = 1/sqrt(blk + eps) -> out (B, 32, hc-2, wc-2), all           \
       contiguous (V: torch's lanes for T). */                                                                   \
    int hog_normalise_##SUF(const T *hist, const T *nrm, int64_t B, int64_t hc, int64_t wc, int64_t V, T *out) { \
        const int64_t oh = hc - 2, ow = wc - 2, M = oh * ow, seq = torch_seq_columns(M, V);                      \
        T *t = (T *)malloc(sizeof(T) * 18 * ow);                                                                 \
        if (!t) return 1;                                                                                        \
        for (int64_t b = 0; b < B; b++)                                                                          \
            for (int64_t r = 0; r < oh; r++)                                                                     \
                normalise_span_##SUF(hist + b * 18 * hc * wc, nrm + b * (hc - 1) * (wc - 1), hc, wc, r, 0, ow,   \
                                     seq - r * ow, t, out + b * 32 * M + r * ow, M);                             \
        free(t);                                                                                                 \
        return 0;                                                                                                \
    }                                                                                                            \
                                                                                                                 \
    /* hog_normalise's output cells of L levels straight into their padded feature maps (atlas._features):     \
       level l covers output cells (cy, cx) .. (cy + h - 1, cx + w - 1) (geom[4l .. 4l+3] = cy, cx, h, w) and  \
       goes to outs[l], contiguous (B / groups, 32 * groups, h + 2 py, w + 2 px): image b = g * (B / groups)   \
       + i to batch row i, channels 32 g .. 32 g + 31, the features in the middle, zeros around them with     \
       channel 31 (truncation) 1 there. */                                                                       \
    int hog_features_##SUF(const T *hist, const T *nrm, int64_t B, int64_t hc, int64_t wc, int64_t V, int64_t L,  \
                           const int64_t *geom, T *const *outs, int64_t groups, int64_t py, int64_t px) {         \
        const int64_t ow = wc - 2, seq = torch_seq_columns((hc - 2) * ow, V), bo = B / groups;                   \
        int64_t wmax = 1;                                                                                        \
        for (int64_t l = 0; l < L; l++) wmax = geom[4 * l + 3] > wmax ? geom[4 * l + 3] : wmax;                  \
        T *t = (T *)malloc(sizeof(T) * 18 * wmax);                                                               \
        if (!t) return 1;                                                                                        \
        for (int64_t l = 0; l < L; l++) {                                                                        \
            const int64_t cy = geom[4 * l], cx = geom[4 * l + 1], h = geom[4 * l + 2], w = geom[4 * l + 3];     \
            const int64_t H2 = h + 2 * py, W2 = w + 2 * px, cs = H2 * W2;                                        \
            for (int64_t b = 0; b < B; b++) {                                                                    \
                T *ob = outs[l] + ((b % bo) * 32 * groups + 32 * (b / bo)) * cs;                                 \
                for (int ch = 0; ch < 32; ch++) {                                                                \
                    T *p = ob + ch * cs;                                                                         \
                    const T v = ch == 31 ? (T)1 : (T)0;                                                          \
                    for (int64_t i = 0; i < py * W2; i++) p[i] = v, p[(H2 - py) * W2 + i] = v;                  \
                    for (int64_t r = py; r < H2 - py; r++)                                                       \
                        for (int64_t i = 0; i < px; i++) p[r * W2 + i] = v, p[r * W2 + W2 - px + i] = v;        \
                }                                                                                                \
                for (int64_t r = 0; r < h; r++)                                                                  \
                    normalise_span_##SUF(hist + b * 18 * hc * wc, nrm + b * (hc - 1) * (wc - 1), hc, wc, cy + r,  \
                                         cx, w, seq - (cy + r) * ow - cx, t, ob + (py + r) * W2 + px, cs);       \
            }                                                                                                    \
        }                                                                                                        \
        free(t);                                                                                                 \
        return 0;                                                                                                \
    }
NORMALISE(float, f32)
NORMALISE(double, f64)
