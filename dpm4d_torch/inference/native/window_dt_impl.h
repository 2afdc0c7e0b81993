/* Body of window_dt.c for one element type: included with T (float or double), I (the
 * integer type of the same width) and SUF (f32 or f64) defined. */

#define CAT_(a, b) a##_##b
#define CAT(a, b) CAT_(a, b)
#define FN(name) CAT(name, SUF)
#define NV ((int64_t)(VBYTES / sizeof(T)))

typedef T FN(vec) __attribute__((vector_size(VBYTES)));
typedef I FN(ivec) __attribute__((vector_size(VBYTES)));
typedef uint8_t FN(bvec) __attribute__((vector_size(VBYTES / sizeof(T)))); /* one byte per lane */
#define VEC FN(vec)
#define IVEC FN(ivec)

/* v where v > a, else a (torch.maximum for non-NaN values): the x86 max instruction has
   exactly these semantics; elsewhere a compare and a select */
static inline VEC FN(vmax)(VEC v, VEC a) {
#if defined(HW_MAX_f32)
    return (VEC)CAT(HW_MAX, SUF)(v, a);
#else
    IVEC m = (IVEC)(v > a);
    return (VEC)(((IVEC)v & m) | ((IVEC)a & ~m));
#endif
}
static inline VEC FN(vmin)(VEC v, VEC a) {
    IVEC m = (IVEC)(v < a);
    return (VEC)(((IVEC)v & m) | ((IVEC)a & ~m));
}
static inline VEC FN(vload)(const T *p) {
    VEC v;
    memcpy(&v, p, sizeof v);
    return v;
}
static inline VEC FN(vfill)(T x) {
    VEC v;
    for (int i = 0; i < NV; ++i) v[i] = x;
    return v;
}
static inline int64_t FN(round_up)(int64_t w) { return (w + NV - 1) / NV * NV; }
/* dst[0..n) = src[0..n) (short rows: inline blocks instead of a library call per row) */
static inline void FN(copy)(T *restrict dst, const T *restrict src, int64_t n) {
    int64_t i = 0;
    for (; i + NV <= n; i += NV) {
        VEC v;
        memcpy(&v, src + i, sizeof v);
        memcpy(dst + i, &v, sizeof v);
    }
    for (; i < n; ++i) dst[i] = src[i];
}
static inline void FN(fill)(T *p, int64_t n, T x) {
    for (int64_t i = 0; i < n; ++i) p[i] = x;
}

/* one block of NV outputs: out[c] = max_j in[c + j * stride] - pen[j], in four independent
   chains of maxima (a maximum's latency would otherwise bound the loop; the maximum is
   exact, so their order does not change the result) */
static inline VEC FN(block_max)(const T *restrict in, int64_t stride, const T *restrict pen, int64_t K) {
    VEC a0 = FN(vfill)(-INFINITY), a1 = a0, a2 = a0, a3 = a0;
    int64_t j = 0;
    for (; j + 4 <= K; j += 4) {
        a0 = FN(vmax)(FN(vload)(in + j * stride) - pen[j], a0);
        a1 = FN(vmax)(FN(vload)(in + (j + 1) * stride) - pen[j + 1], a1);
        a2 = FN(vmax)(FN(vload)(in + (j + 2) * stride) - pen[j + 2], a2);
        a3 = FN(vmax)(FN(vload)(in + (j + 3) * stride) - pen[j + 3], a3);
    }
    for (; j < K; ++j) a0 = FN(vmax)(FN(vload)(in + j * stride) - pen[j], a0);
    return FN(vmax)(FN(vmax)(a0, a1), FN(vmax)(a2, a3));
}

/* the largest / smallest lane */
static inline T FN(hmax)(VEC v) {
#if defined(HW_REDUCE_MAX_f32)
    return CAT(HW_REDUCE_MAX, SUF)(v);
#else
    T m = v[0];
    for (int i = 1; i < NV; ++i) m = v[i] > m ? v[i] : m;
    return m;
#endif
}
static inline T FN(hmin)(VEC v) {
#if defined(HW_REDUCE_MIN_f32)
    return CAT(HW_REDUCE_MIN, SUF)(v);
#else
    T m = v[0];
    for (int i = 1; i < NV; ++i) m = v[i] < m ? v[i] : m;
    return m;
#endif
}

/* maximum of p[0..n) (-inf when empty); lanes of *bad set where a NaN is among them (the
   caller reduces that once per map) */
static inline T FN(line_max)(const T *p, int64_t n, IVEC *bad) {
    VEC a = FN(vfill)(-INFINITY);
    int64_t c = 0;
    for (; c + NV <= n; c += NV) {
        const VEC v = FN(vload)(p + c);
        a = FN(vmax)(v, a);
        *bad |= (IVEC)(v != v);
    }
    if (c < n) { /* the tail in a -inf padded vector */
        VEC v = FN(vfill)(-INFINITY);
        memcpy(&v, p + c, sizeof(T) * (size_t)(n - c));
        a = FN(vmax)(v, a);
        *bad |= (IVEC)(v != v);
    }
    return FN(hmax)(a);
}

/* The window of a map: candidates j = 0 .. 2r of output c at c + start + j, spring offset
   d = dc + r - j, penalty q(d) = a d^2 + b d evaluated as the tensor code does, (a*d)*d + b*d.
   Outside the window a convex spring (a > 0) costs at least q_out = min(q(dc - r - 1),
   q(dc + r + 1)), so an output above max(line) - q_out (plus a rounding margin) is the maximum
   of its whole line; every other output is searched over its whole line. */
static inline T FN(spring)(T a, T b, T d) { return a * d * d + b * d; }
static inline void FN(window)(T a, T b, int64_t dc, int64_t r, T *pen, T *q_out, int *convex) {
    for (int64_t j = 0; j <= 2 * r; ++j) pen[j] = FN(spring)(a, b, (T)(dc + r - j));
    const T lo = FN(spring)(a, b, (T)(dc - r - 1)), hi = FN(spring)(a, b, (T)(dc + r + 1));
    *q_out = lo < hi ? lo : hi;
    *convex = a > 0;
}
/* the value an output of a line with maximum mx must exceed to need no search (+inf for a
   non-convex spring: always search; else NaN for an empty line: nothing to search), in the
   order of the tensor code's _certificate */
static inline T FN(threshold)(T mx, T q_out, int convex, T eps8) {
    if (!convex) return INFINITY;
    if (!(mx > -INFINITY)) return NAN;
    const T am = mx < 0 ? -mx : mx, aq = q_out < 0 ? -q_out : q_out;
    return (mx - q_out) + eps8 * ((am + aq) + 1);
}
/* The exhaustive search of output c over a line of n cells: max_x line[x] - q(d), d = c + off
   - x, x in [0, n). Its penalties for a whole line: pf[k] = q(off + n - 1 - k), k = 0 .. 2n - 2,
   so that output c's candidate x has its penalty at pf[n - 1 - c + x], increasing with x. */
static inline void FN(line_penalties)(T *pf, int64_t n, int64_t off, T a, T b) {
    for (int64_t k = 0; k <= 2 * (n - 1); ++k) pf[k] = FN(spring)(a, b, (T)(off + n - 1 - k));
}
/* the exhaustive search of one output of a contiguous line, NV candidates at a time: the
   maximum of p[x] - pen[x] over x in [0, n) (pen = pf + n - 1 - c; exact in any order) */
static inline T FN(exhaustive_row)(const T *p, const T *pen, int64_t n) {
    VEC a = FN(vfill)(-INFINITY);
    int64_t x = 0;
    for (; x + NV <= n; x += NV) a = FN(vmax)(FN(vload)(p + x) - FN(vload)(pen + x), a);
    T m = FN(hmax)(a);
    for (; x < n; ++x) {
        const T v = p[x] - pen[x];
        m = v > m ? v : m;
    }
    return m;
}

/* Scratch of one thread: the x pass of one map (R x C), the line buffers and the whole-line
   penalties of the exhaustive searches. */
typedef struct {
    T *tx, *buf, *pn, *mx, *mn, *pf;
} FN(scratch);

static void FN(scratch_free)(FN(scratch) *w) {
    free(w->tx), free(w->buf), free(w->pn), free(w->mx), free(w->mn), free(w->pf);
}

static int FN(scratch_alloc)(FN(scratch) *w, int64_t R, int64_t C, int64_t K) {
    const int64_t cp = FN(round_up)(C);
    /* zeroed, with a block of slack: the x pass stores whole blocks and the y pass reads whole
       blocks of its rows in place; the cells beyond a level's width that it reads (zeros, or
       lanes of the x pass's last block) are ordinary numbers, never stored as values */
    w->tx = (T *)calloc((size_t)(R * C + cp), sizeof(T));
    w->buf = (T *)malloc(sizeof(T) * (size_t)(cp + K));
    w->pn = (T *)malloc(sizeof(T) * (size_t)K);
    w->mx = (T *)malloc(sizeof(T) * (size_t)cp);
    w->mn = (T *)malloc(sizeof(T) * (size_t)cp);
    w->pf = (T *)malloc(sizeof(T) * (size_t)(2 * (R > C ? R : C)));
    if (!w->tx || !w->buf || !w->pn || !w->mx || !w->mn || !w->pf) {
        FN(scratch_free)(w);
        return 1;
    }
    return 0;
}

/* x pass of one map: lines are the rows of each level of sm (R x C); writes the level cells
   of tx (row stride C). Returns the number of outputs searched exhaustively. */
static int64_t FN(x_pass)(const T *sm, T *tx, FN(scratch) *w, int64_t C, int64_t L, const int64_t *row0,
                          const int64_t *hs, const int64_t *ws, T a, T b, int64_t off, int64_t dc, int64_t r,
                          T eps8, int *nan) {
    const int64_t K = 2 * r + 1;
    T q_out, *buf = w->buf, *pn = w->pn;
    int convex;
    FN(window)(a, b, dc, r, pn, &q_out, &convex);
    const int64_t st = off - dc - r;
    int64_t nf = 0;
    IVEC bad = (IVEC)(FN(vfill)(0) != FN(vfill)(0));
    for (int64_t l = 0; l < L; ++l) {
        const int64_t wl = ws[l], wp = FN(round_up)(wl), nb = wp + K - 1;
        /* buf[i] = column i + st of the row (-inf outside the level) */
        int64_t i0 = -st, i1 = wl - st;
        i0 = i0 < 0 ? 0 : (i0 > nb ? nb : i0);
        i1 = i1 < i0 ? i0 : (i1 > nb ? nb : i1);
        FN(fill)(buf, i0, -INFINITY);
        FN(fill)(buf + i1, nb - i1, -INFINITY);
        int have_pf = 0; /* the level's whole-row penalties, computed at its first fallback */
        for (int64_t y = 0; y < hs[l]; ++y) {
            const T *line = sm + (row0[l] + y) * C;
            /* the row's outputs go straight into tx: whole blocks, whose lanes past the level's
               width land in cells that nothing reads as values (the slack at tx's end holds
               the last row's) */
            T *trow = tx + (row0[l] + y) * C;
            FN(copy)(buf + i0, line + i0 + st, i1 - i0);
            VEC mn = FN(vfill)(INFINITY);
            T m = INFINITY; /* the minimum over the level's columns only */
            for (int64_t c = 0; c < wp; c += NV) {
                const VEC v = FN(block_max)(buf + c, 1, pn, K);
                memcpy(trow + c, &v, sizeof v);
                if (c + NV <= wl)
                    mn = FN(vmin)(v, mn);
                else
                    for (int64_t i = 0; i < wl - c; ++i) m = v[i] < m ? v[i] : m;
            }
            const T hm = FN(hmin)(mn);
            m = hm < m ? hm : m;
            const T thr = FN(threshold)(FN(line_max)(line, wl, &bad), q_out, convex, eps8);
            if (m <= thr) {
                if (!have_pf) FN(line_penalties)(w->pf, wl, off, a, b), have_pf = 1;
                for (int64_t c = 0; c < wl; ++c) {
                    if (trow[c] <= thr) {
                        trow[c] = FN(exhaustive_row)(line, w->pf + (wl - 1 - c), wl);
                        ++nf;
                    }
                }
            }
        }
    }
    for (int i = 0; i < NV; ++i)
        if (bad[i]) *nan = 1;
    return nf;
}

/* y pass of one map: lines are the columns of each level of tx; writes the level cells of om
   and, per level, the column maxima of tx into cm (L x C, -inf beyond the level's width). */
static int64_t FN(y_pass)(const T *tx, T *om, T *cm, FN(scratch) *w, int64_t C, int64_t L, const int64_t *row0,
                          const int64_t *hs, const int64_t *ws, T a, T b, int64_t off, int64_t dc, int64_t r,
                          T eps8) {
    const int64_t K = 2 * r + 1;
    T q_out, *pn = w->pn, *mx = w->mx, *mn = w->mn;
    int convex;
    FN(window)(a, b, dc, r, pn, &q_out, &convex);
    const int64_t st = off - dc - r;
    int64_t nf = 0;
    for (int64_t l = 0; l < L; ++l) {
        const int64_t wl = ws[l], h = hs[l], wp = FN(round_up)(wl);
        const T *sl = tx + row0[l] * C;
        T *ol = om + row0[l] * C;
        FN(fill)(mx, wp, -INFINITY);
        FN(fill)(mn, wp, INFINITY);
        for (int64_t y = 0; y < h; ++y) {
            const T *in = sl + y * C;
            int64_t c = 0;
            for (; c + NV <= wl; c += NV) {
                const VEC v = FN(vmax)(FN(vload)(in + c), FN(vload)(mx + c));
                memcpy(mx + c, &v, sizeof v);
            }
            for (; c < wl; ++c) mx[c] = in[c] > mx[c] ? in[c] : mx[c];
        }
        for (int64_t y = 0; y < h; ++y) {
            /* the candidates inside the level: rows y + st + j, j in [j0, j1), read in place
               (lanes beyond the level's width read other cells and are never stored) */
            const int64_t j0 = y + st < 0 ? -(y + st) : 0, j1 = h - (y + st) < K ? h - (y + st) : K;
            T *orow = ol + y * C;
            for (int64_t c = 0; c < wp; c += NV) {
                const VEC v = j1 > j0 ? FN(block_max)(sl + (y + st + j0) * C + c, C, pn + j0, j1 - j0)
                                      : FN(vfill)(-INFINITY);
                /* whole blocks within the row (lanes past the level's width are overwritten
                   with -inf afterwards); the row's last cells lane by lane */
                if (c + NV <= C)
                    memcpy(orow + c, &v, sizeof v);
                else
                    for (int64_t i = 0; i < wl - c; ++i) orow[c + i] = v[i];
                const VEC m = FN(vmin)(v, FN(vload)(mn + c));
                memcpy(mn + c, &m, sizeof m);
            }
        }
        /* the outputs the certificate cannot vouch for: their whole column, NV columns at a
           time (the exhaustive search's candidates and float operations; lanes beyond the level's
           width or not in need read other cells and are never stored) */
        int have_pf = 0;
        for (int64_t c0 = 0; c0 < wl; c0 += NV) {
            const int64_t nl = wl - c0 < NV ? wl - c0 : NV;
            T thr[NV];
            int any = 0;
            for (int64_t i = 0; i < nl; ++i) {
                thr[i] = FN(threshold)(mx[c0 + i], q_out, convex, eps8);
                any |= mn[c0 + i] <= thr[i];
            }
            if (!any) continue;
            if (!have_pf) FN(line_penalties)(w->pf, h, off, a, b), have_pf = 1;
            for (int64_t y = 0; y < h; ++y) {
                T *o = ol + y * C + c0;
                int need = 0;
                for (int64_t i = 0; i < nl; ++i) need |= o[i] <= thr[i];
                if (!need) continue;
                const VEC v = FN(block_max)(sl + c0, C, w->pf + (h - 1 - y), h);
                for (int64_t i = 0; i < nl; ++i) {
                    if (o[i] <= thr[i]) {
                        o[i] = v[i];
                        ++nf;
                    }
                }
            }
        }
        T *cx = cm + l * C;
        memcpy(cx, mx, sizeof(T) * (size_t)wl);
        FN(fill)(cx + wl, C - wl, -INFINITY);
    }
    return nf;
}

/* The distance transform of maps [n0, n1): the x pass of a map into thread scratch, then its
   y pass into out, so the intermediate never leaves the cache. s: (M, R, C), transform n reads
   map src[n] (src NULL: map n); per transform n the x spring ax, bx, offset offx, rounded rest
   offset dcx (window radius rx), and the same for y. out: (N, R, C), -inf outside the levels;
   cmax: (N, L, C) the y pass's column maxima; nfx, nfy: (N,) outputs searched exhaustively.
   Returns 0, 1 when out of memory, 2 when an input line holds a NaN (the caller then runs the
   tensor code, whose maximum propagates NaN where this one would drop it). */
int FN(dt_passes)(const T *s, const int64_t *src, int64_t n0, int64_t n1, int64_t R, int64_t C, int64_t L,
                  const int64_t *row0, const int64_t *hs, const int64_t *ws, const T *ax, const T *bx,
                  const int64_t *offx, const int64_t *dcx, int64_t rx, const T *ay, const T *by,
                  const int64_t *offy, const int64_t *dcy, int64_t ry, T eps8, T *out, T *cmax, int64_t *nfx,
                  int64_t *nfy) {
    FN(scratch) w;
    const int64_t kmax = 2 * (rx > ry ? rx : ry) + 1;
    if (FN(scratch_alloc)(&w, R, C, kmax)) return 1;
    int nan = 0;
    for (int64_t n = n0; n < n1; ++n) {
        const T *sm = s + (src ? src[n] : n) * R * C;
        T *om = out + n * R * C;
        nfx[n] = FN(x_pass)(sm, w.tx, &w, C, L, row0, hs, ws, ax[n], bx[n], offx[n], dcx[n], rx, eps8, &nan);
        nfy[n] = FN(y_pass)(w.tx, om, cmax + n * L * C, &w, C, L, row0, hs, ws, ay[n], by[n], offy[n], dcy[n], ry,
                            eps8);
        /* -inf outside the levels: right of each level and the rows between them */
        int64_t next = 0;
        for (int64_t l = 0; l < L; ++l) {
            FN(fill)(om + next * C, (row0[l] - next) * C, -INFINITY);
            for (int64_t y = 0; y < hs[l]; ++y) FN(fill)(om + (row0[l] + y) * C + ws[l], C - ws[l], -INFINITY);
            next = row0[l] + hs[l];
        }
        FN(fill)(om + next * C, (R - next) * C, -INFINITY);
    }
    FN(scratch_free)(&w);
    return nan ? 2 : 0;
}

/* torch.amax of a level row (its cells past the width are -inf): NaN when one is NaN */
static inline T FN(row_amax)(const T *p, int64_t n) {
    T m = -INFINITY;
    int nan = 0;
    for (int64_t x = 0; x < n; ++x) {
        m = p[x] > m ? p[x] : m;
        nan |= p[x] != p[x];
    }
    return nan ? (T)NAN : m;
}

/* The x pass at one output (column col of a level row srow of width w), with its arg-max:
   the lowest column among ties. The window first, certified by the row maximum (*rmax, or
   computed from the row when rmax is NULL); the whole row where the certificate fails (only
   if `search`). As packed_argmax_at's tensor code: with no finite candidate the arg-max is
   the window's first column (clamped). */
static inline T FN(x_at)(const T *srow, int64_t w, int64_t col, T a, T b, int64_t off, int64_t dc, int64_t r,
                         const T *pen, T q_out, int convex, int certify, const T *rmax, int search, T eps8,
                         int64_t *arg) {
    const int64_t x0 = col + off - dc - r;
    T best = -INFINITY;
    int64_t bx = x0;
    if (certify) {
        for (int64_t j = 0; j <= 2 * r; ++j) {
            const int64_t x = x0 + j;
            if (x < 0 || x >= w) continue;
            const T v = srow[x] - pen[j];
            if (v > best) best = v, bx = x;
        }
    }
    if (search && (!certify || best <= FN(threshold)(rmax ? *rmax : FN(row_amax)(srow, w), q_out, convex, eps8))) {
        best = -INFINITY, bx = 0;
        for (int64_t x = 0; x < w; ++x) {
            const T v = srow[x] - FN(spring)(a, b, (T)(col + off - x));
            if (v > best) best = v, bx = x;
        }
    }
    *arg = bx < 0 ? 0 : (bx > w - 1 ? w - 1 : bx);
    return best;
}

/* Value and arg-max of the distance transform at single outputs (packed_argmax_at): query q
   reads map maps[q] of s (M, R, C) at the flat canvas cell cells[q] with springs (Q, 4) and
   offsets (Q, 2) and rounded rest offsets dcs (Q, 2); rmax (M, R) row maxima of s (NULL: each
   visited row's from the row itself, the same value); cmax (Q,) the column maximum of the x pass
   at the output's level column (NULL: the y pass searches the whole column); rlev (R,) the
   level of each canvas row. Ties go to the lowest row, then the lowest column. */
int FN(dt_argmax_at)(const T *s, int64_t R, int64_t C, const int64_t *rlev, const int64_t *row0, const int64_t *hs,
                     const int64_t *ws, int64_t q0, int64_t q1, const int64_t *maps, const int64_t *cells,
                     const T *springs, const int64_t *offsets, const int64_t *dcs, int64_t rx, int64_t ry,
                     int certify, const T *cmax, const T *rmax, T eps8, T *val, int64_t *arg) {
    const int64_t kx = 2 * rx + 1, ky = 2 * ry + 1;
    T *penx = (T *)malloc(sizeof(T) * (size_t)kx), *peny = (T *)malloc(sizeof(T) * (size_t)ky);
    if (!penx || !peny) {
        free(penx), free(peny);
        return 1;
    }
    (void)R;
    for (int64_t q = q0; q < q1; ++q) {
        const int64_t m = maps[q], row = cells[q] / C, col = cells[q] % C, l = rlev[row];
        const int64_t r0 = row0[l], h = hs[l], w = ws[l], y = row - r0;
        const T a1 = springs[4 * q], b1 = springs[4 * q + 1], a2 = springs[4 * q + 2], b2 = springs[4 * q + 3];
        const int64_t ox = offsets[2 * q], oy = offsets[2 * q + 1];
        T qx, qy;
        int cvx, cvy;
        const int64_t dcx = dcs[2 * q], dcy = dcs[2 * q + 1];
        FN(window)(a1, b1, dcx, rx, penx, &qx, &cvx);
        FN(window)(a2, b2, dcy, ry, peny, &qy, &cvy);
        const T *sm = s + m * R * C, *rm = rmax ? rmax + m * R : NULL;
        T best = -INFINITY;
        int64_t brow = 0, bcol = 0;
        if (certify) {
            const int64_t y0 = y + oy - dcy - ry;
            for (int64_t k = 0; k < ky; ++k) {
                const int64_t yc = y0 + k;
                const int inside = yc >= 0 && yc < h;
                if (!inside && k > 0) continue; /* (candidate 0 names the arg-max when nothing is finite) */
                const int64_t rr = r0 + (yc < 0 ? 0 : (yc > h - 1 ? h - 1 : yc));
                int64_t tc;
                const T tx = FN(x_at)(sm + rr * C, w, col, a1, b1, ox, dcx, rx, penx, qx, cvx, 1, rm ? rm + rr : NULL, inside, eps8, &tc);
                const T v = inside ? tx - peny[k] : -INFINITY;
                if (k == 0 || v > best) best = v, brow = yc, bcol = tc;
            }
        }
        if (!certify || !cmax || best <= FN(threshold)(cmax[q], qy, cvy, eps8)) {
            /* the whole level column: the x pass at every row */
            best = -INFINITY, brow = 0, bcol = 0;
            for (int64_t yc = 0; yc < h; ++yc) {
                int64_t tc;
                const T tx = FN(x_at)(sm + (r0 + yc) * C, w, col, a1, b1, ox, dcx, rx, penx, qx, cvx, certify,
                                      rm ? rm + r0 + yc : NULL, 1, eps8, &tc);
                const T v = tx - FN(spring)(a2, b2, (T)(y + oy - yc));
                if (yc == 0 || v > best) best = v, brow = yc, bcol = tc;
            }
        }
        brow = brow < 0 ? 0 : (brow > h - 1 ? h - 1 : brow);
        val[q] = best;
        arg[q] = (r0 + brow) * C + bcol;
    }
    free(penx), free(peny);
    return 0;
}

/* The messages of equation 4 (kernels.best_child): for rows j = b * M + m in [j0, j1),
   msg[j, x] = max_k vals[b, idx[m, k], x] + bias[m, k] (-1e10 where forb[m, k]: no bias), and
   kbest[j, x] the arg-max k, the lowest among ties (a later k must be strictly better), in T,
   or as bytes in kbest8 when that is not NULL (the arg-max is kept as integers either way).
   vals: (B, N, RC). Returns 0, or 2 when a value is NaN (the tensor code propagates it). */
static inline void FN(best_child_row)(const T *vals, int64_t N, int64_t RC, const int64_t *idx, const T *bias,
                                      const uint8_t *forb, int64_t Tk, int64_t b, int64_t m, T *o, T *kb,
                                      uint8_t *kb8, IVEC *bad, int *nan) {
    const T forbidden = (T)(-1e10);
    int64_t x = 0;
    for (; x + NV <= RC; x += NV) {
        VEC best = forb[m * Tk] ? FN(vfill)(forbidden) : FN(vload)(vals + (b * N + idx[m * Tk]) * RC + x) + bias[m * Tk];
        IVEC kv = (IVEC)FN(vfill)(0); /* the arg-max k as integers (all bits 0: integer 0 too) */
        *bad |= (IVEC)(best != best);
        for (int64_t k = 1; k < Tk; ++k) {
            const VEC c = forb[m * Tk + k] ? FN(vfill)(forbidden)
                                           : FN(vload)(vals + (b * N + idx[m * Tk + k]) * RC + x) + bias[m * Tk + k];
            const IVEC better = (IVEC)(c > best);
            *bad |= (IVEC)(c != c);
            best = FN(vmax)(c, best);
            kv = (better & (I)k) | (kv & ~better);
        }
        memcpy(o + x, &best, sizeof best);
        if (kb8) {
            const FN(bvec) k8 = __builtin_convertvector(kv, FN(bvec));
            memcpy(kb8 + x, &k8, sizeof k8);
        } else {
            const VEC kf = __builtin_convertvector(kv, VEC);
            memcpy(kb + x, &kf, sizeof kf);
        }
    }
    for (; x < RC; ++x) {
        T best = forb[m * Tk] ? forbidden : vals[(b * N + idx[m * Tk]) * RC + x] + bias[m * Tk], kv = 0;
        if (best != best) *nan = 1;
        for (int64_t k = 1; k < Tk; ++k) {
            const T c = forb[m * Tk + k] ? forbidden : vals[(b * N + idx[m * Tk + k]) * RC + x] + bias[m * Tk + k];
            if (c != c) *nan = 1;
            if (c > best) best = c, kv = (T)k;
        }
        o[x] = best;
        if (kb8)
            kb8[x] = (uint8_t)kv;
        else
            kb[x] = kv;
    }
}

int FN(best_child)(const T *vals, int64_t N, int64_t RC, const int64_t *idx, const T *bias, const uint8_t *forb,
                   int64_t M, int64_t Tk, int64_t j0, int64_t j1, T *msg, T *kbest, uint8_t *kbest8) {
    IVEC bad = (IVEC)(FN(vfill)(0) != FN(vfill)(0));
    int nan = 0;
    for (int64_t j = j0; j < j1; ++j) {
        const int64_t b = j / M, m = j % M;
        FN(best_child_row)(vals, N, RC, idx, bias, forb, Tk, b, m, msg + j * RC, kbest8 ? NULL : kbest + j * RC,
                           kbest8 ? kbest8 + j * RC : NULL, &bad, &nan);
    }
    for (int i = 0; i < NV; ++i)
        if (bad[i]) nan = 1;
    return nan ? 2 : 0;
}

#undef VEC
#undef IVEC
#undef NV
#undef FN
#undef CAT
#undef CAT_
