/* Feature-pyramid hot loops as a small C kernel for CPU tensors (dpm4d_torch.features.native).
 *
 * Two kinds of loops, each the tensor code's float operations in the tensor code's order
 * (compiled without fast-math and with -ffp-contract=off: every product and sum is one
 * IEEE rounding, as in the tensor ops), so the results are the tensor code's bit for bit:
 *
 * - rs_rows / rs_cols: one exact 1-D resampling pass (resize or reduce) along the rows or
 *   the columns of P planes; output d is ((s[i0]*w0 + s[i1]*w1) + ...) over its terms
 *   start[d] .. start[d+1]-1, in order (features/resample.py gives the terms).
 * - hog_band_rgb / hog_band_depth: for canvas-interior rows r0 .. r1-1 of a pyramid canvas,
 *   the centred-difference gradients (strongest of C channels, strict first-wins; or the
 *   masked depth gradients), the orientation bin by the reference's literal scan over the
 *   4-decimal unit vectors (strict comparisons; features/atlas.py's bins equal it) and the
 *   magnitude: float32 sqrt(dx*dx + dy*dy) rounded once (as torch's float64 -> float32 sqrt),
 *   or the float64 square for the caller to take torch's sqrt of (torch's float64 sqrt is not
 *   always the correctly rounded one that C's is).
 *
 * The loops over a row are plain array loops so that the compiler vectorises them.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>

static const double UU[9] = {1.0000, 0.9397, 0.7660, 0.5000, 0.1736, -0.1736, -0.5000, -0.7660, -0.9397};
static const double VV[9] = {0.0000, 0.3420, 0.6428, 0.8660, 0.9848, 0.9848, 0.8660, 0.6428, 0.3420};

/* dst[p, d, x] = sum_t w[t] * src[p, idx[t], x] (t = start[d] .. start[d+1]-1, in order), x < L.
   Strides in elements. */
int rs_rows(const double *src, int64_t P, int64_t src_ps, int64_t src_rs, int64_t L, double *dst, int64_t dst_ps,
            int64_t dst_rs, int64_t D, const int64_t *start, const int64_t *idx, const double *w) {
    for (int64_t p = 0; p < P; p++) {
        for (int64_t d = 0; d < D; d++) {
            double *o = dst + p * dst_ps + d * dst_rs;
            int64_t t = start[d], t1 = start[d + 1];
            const double *s = src + p * src_ps + idx[t] * src_rs;
            const double w0 = w[t];
            for (int64_t x = 0; x < L; x++) o[x] = s[x] * w0;
            for (t = t + 1; t < t1; t++) {
                const double *st = src + p * src_ps + idx[t] * src_rs;
                const double wt = w[t];
                for (int64_t x = 0; x < L; x++) o[x] = o[x] + st[x] * wt;
            }
        }
    }
    return 0;
}

/* dst[p, r, d] = sum_t w[t] * src[p, r, idx[t]] (t = start[d] .. start[d+1]-1, in order), r < R. */
int rs_cols(const double *src, int64_t P, int64_t src_ps, int64_t src_rs, int64_t R, double *dst, int64_t dst_ps,
            int64_t dst_rs, int64_t D, const int64_t *start, const int64_t *idx, const double *w) {
    for (int64_t p = 0; p < P; p++) {
        for (int64_t r = 0; r < R; r++) {
            const double *s = src + p * src_ps + r * src_rs;
            double *o = dst + p * dst_ps + r * dst_rs;
            for (int64_t d = 0; d < D; d++) {
                int64_t t = start[d], t1 = start[d + 1];
                double acc = s[idx[t]] * w[t];
                for (t = t + 1; t < t1; t++) acc = acc + s[idx[t]] * w[t];
                o[d] = acc;
            }
        }
    }
    return 0;
}

/* The literal scan on a row of gradients: bins (0..17) of n pixels. */
static void scan_row(const double *gx, const double *gy, double *best, int32_t *o, int64_t n) {
    for (int64_t j = 0; j < n; j++) {
        best[j] = 0.0;
        o[j] = 0;
    }
    for (int k = 0; k < 9; k++) {
        const double u = UU[k], v = VV[k];
        for (int64_t j = 0; j < n; j++) {
            double dot = gx[j] * u + gy[j] * v;
            double b = best[j];
            int pos = dot > b, neg = -dot > b;
            o[j] = pos ? k : (neg ? k + 9 : o[j]);
            best[j] = pos ? dot : (neg ? -dot : b);
        }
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

/* The row buffers of a band kernel: a row's gradients, squared magnitudes and scan state (n
   pixels each), and its bins. */
typedef struct {
    double *buf, *gx, *gy, *m2, *best;
    int32_t *o;
} band_rows;

static int band_rows_alloc(band_rows *w, int64_t n) {
    w->buf = (double *)malloc(sizeof(double) * 4 * n);
    w->o = (int32_t *)malloc(sizeof(int32_t) * n);
    if (!w->buf || !w->o) {
        free(w->buf);
        free(w->o);
        return 1;
    }
    w->gx = w->buf, w->gy = w->buf + n, w->m2 = w->buf + 2 * n, w->best = w->buf + 3 * n;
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
    scan_row(w->gx, w->gy, w->best, w->o, n);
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
            for (int64_t b = 0; b < B; b++) {                                                                  \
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
