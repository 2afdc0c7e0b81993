/* Body of window_dt.c for one element type: included with T (float or double), I (the
 * integer type of the same width) and SUF (f32 or f64) defined. */

#define CAT_(a, b) a##_##b
#define CAT(a, b) CAT_(a, b)
#define FN(name) CAT(name, SUF)
#define NV ((int64_t)(VBYTES / sizeof(T)))

typedef T FN(vec) __attribute__((vector_size(VBYTES)));
typedef I FN(ivec) __attribute__((vector_size(VBYTES)));
#define VEC FN(vec)
#define IVEC FN(ivec)

/* v where v > a, else a (torch.maximum for non-NaN values), as a compare and a select */
static inline VEC FN(vmax)(VEC v, VEC a) {
    IVEC m = (IVEC)(v > a);
    return (VEC)(((IVEC)v & m) | ((IVEC)a & ~m));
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
static inline void FN(fill)(T *p, int64_t n, T x) {
    for (int64_t i = 0; i < n; ++i) p[i] = x;
}

/* one block of NV outputs: out[c] = max_j in[c + j * stride] - pen[j] */
static inline VEC FN(block_max)(const T *restrict in, int64_t stride, const T *restrict pen, int64_t K) {
    VEC a = FN(vfill)(-INFINITY);
    for (int64_t j = 0; j < K; ++j) a = FN(vmax)(FN(vload)(in + j * stride) - pen[j], a);
    return a;
}

/* maximum of p[0..n) (-inf when empty); *nan set when a NaN is among them */
static inline T FN(line_max)(const T *p, int64_t n, int *nan) {
    VEC a = FN(vfill)(-INFINITY);
    IVEC bad = (IVEC)(a != a);
    int64_t c = 0;
    for (; c + NV <= n; c += NV) {
        const VEC v = FN(vload)(p + c);
        a = FN(vmax)(v, a);
        bad |= (IVEC)(v != v);
    }
    T m = -INFINITY;
    for (int i = 0; i < NV; ++i) {
        m = a[i] > m ? a[i] : m;
        if (bad[i]) *nan = 1;
    }
    for (; c < n; ++c) {
        m = p[c] > m ? p[c] : m;
        if (p[c] != p[c]) *nan = 1;
    }
    return m;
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
/* the value an output of a line with maximum mx must exceed to need no search (NaN for an
   empty line: nothing to search; +inf for a non-convex spring: always search) */
static inline T FN(threshold)(T mx, T q_out, int convex, T eps8) {
    if (!(mx > -INFINITY)) return NAN;
    if (!convex) return INFINITY;
    const T am = mx < 0 ? -mx : mx, aq = q_out < 0 ? -q_out : q_out;
    return (mx - q_out) + eps8 * ((am + aq) + 1);
}
/* exhaustive search of output c over a line of n cells p[0], p[step], ...:
   max_x p[x * step] - q(d), d = c + off - x */
static inline T FN(exhaustive)(const T *p, int64_t step, int64_t n, int64_t c, int64_t off, T a, T b) {
    T m = -INFINITY;
    for (int64_t x = 0; x < n; ++x) {
        const T v = p[x * step] - FN(spring)(a, b, (T)(c + off - x));
        m = v > m ? v : m;
    }
    return m;
}

/* x pass: lines are the rows of each level. s: (M, R, C), transform n reads map src[n] (src
   NULL: map n); per transform the spring a[n], b[n], offset off[n], rounded rest offset dc[n];
   window radius r. out: (N, R, C), -inf outside the levels; nfall[n]: outputs searched
   exhaustively. Returns 0, 1 when out of memory, 2 when an input line holds a NaN (the caller
   then runs the tensor code, whose maximum propagates NaN where this one would drop it). */
int FN(dt_pass_x)(const T *s, const int64_t *src, int64_t n0, int64_t n1, int64_t R, int64_t C, int64_t L,
                  const int64_t *row0, const int64_t *hs, const int64_t *ws, const T *a, const T *b,
                  const int64_t *off, const int64_t *dc, int64_t r, T eps8, T *out, int64_t *nfall) {
    const int64_t cp = FN(round_up)(C), K = 2 * r + 1;
    /* buf[i] = column i + start of the row (-inf outside the level), i < cp + K - 1 */
    T *buf = (T *)malloc(sizeof(T) * (size_t)(cp + K));
    T *ob = (T *)malloc(sizeof(T) * (size_t)cp);
    T *pn = (T *)malloc(sizeof(T) * (size_t)K);
    if (!buf || !ob || !pn) {
        free(buf), free(ob), free(pn);
        return 1;
    }
    int nan = 0;
    for (int64_t n = n0; n < n1; ++n) {
        const T *sm = s + (src ? src[n] : n) * R * C;
        T *om = out + n * R * C;
        T q_out;
        int convex;
        FN(window)(a[n], b[n], dc[n], r, pn, &q_out, &convex);
        const int64_t st = off[n] - dc[n] - r;
        int64_t nf = 0;
        FN(fill)(om, R * C, -INFINITY);
        for (int64_t l = 0; l < L; ++l) {
            const int64_t w = ws[l], wp = FN(round_up)(w), nb = wp + K - 1;
            int64_t i0 = -st, i1 = w - st; /* the part of buf that holds level columns */
            i0 = i0 < 0 ? 0 : (i0 > nb ? nb : i0);
            i1 = i1 < i0 ? i0 : (i1 > nb ? nb : i1);
            FN(fill)(buf, i0, -INFINITY);
            FN(fill)(buf + i1, nb - i1, -INFINITY);
            for (int64_t y = 0; y < hs[l]; ++y) {
                const T *line = sm + (row0[l] + y) * C;
                if (i1 > i0) memcpy(buf + i0, line + i0 + st, sizeof(T) * (size_t)(i1 - i0));
                VEC mn = FN(vfill)(INFINITY);
                for (int64_t c = 0; c < wp; c += NV) {
                    const VEC v = FN(block_max)(buf + c, 1, pn, K);
                    memcpy(ob + c, &v, sizeof v);
                }
                FN(fill)(ob + w, wp - w, INFINITY);
                for (int64_t c = 0; c < wp; c += NV) mn = FN(vmin)(FN(vload)(ob + c), mn);
                T m = INFINITY;
                for (int i = 0; i < NV; ++i) m = mn[i] < m ? mn[i] : m;
                const T thr = FN(threshold)(FN(line_max)(line, w, &nan), q_out, convex, eps8);
                if (m <= thr) {
                    for (int64_t c = 0; c < w; ++c) {
                        if (ob[c] <= thr) {
                            ob[c] = FN(exhaustive)(line, 1, w, c, off[n], a[n], b[n]);
                            ++nf;
                        }
                    }
                }
                memcpy(om + (row0[l] + y) * C, ob, sizeof(T) * (size_t)w);
            }
        }
        nfall[n] = nf;
    }
    free(buf), free(ob), free(pn);
    return nan ? 2 : 0;
}

/* y pass: lines are the columns of each level. s, out: (N, R, C); springs as the x pass;
   cmax: (N, L, C) the maximum of each level column of s (-inf beyond the level's width),
   which backtracking's certificate reuses. Returns 0, or 1 when out of memory. */
int FN(dt_pass_y)(const T *s, int64_t n0, int64_t n1, int64_t R, int64_t C, int64_t L, const int64_t *row0,
                  const int64_t *hs, const int64_t *ws, const T *a, const T *b, const int64_t *off,
                  const int64_t *dc, int64_t r, T eps8, T *out, T *cmax, int64_t *nfall) {
    const int64_t cp = FN(round_up)(C), K = 2 * r + 1;
    int64_t hmax = 0;
    for (int64_t l = 0; l < L; ++l) hmax = hs[l] > hmax ? hs[l] : hmax;
    /* the level padded with -inf: row i of buf is level row i + start, row stride wp */
    T *buf = (T *)malloc(sizeof(T) * (size_t)((hmax + K) * cp));
    T *mx = (T *)malloc(sizeof(T) * (size_t)cp);
    T *mn = (T *)malloc(sizeof(T) * (size_t)cp);
    T *ob = (T *)malloc(sizeof(T) * (size_t)cp);
    T *pn = (T *)malloc(sizeof(T) * (size_t)K);
    if (!buf || !mx || !mn || !ob || !pn) {
        free(buf), free(mx), free(mn), free(ob), free(pn);
        return 1;
    }
    for (int64_t n = n0; n < n1; ++n) {
        const T *sm = s + n * R * C;
        T *om = out + n * R * C;
        T q_out;
        int convex;
        FN(window)(a[n], b[n], dc[n], r, pn, &q_out, &convex);
        const int64_t st = off[n] - dc[n] - r;
        int64_t nf = 0;
        FN(fill)(om, R * C, -INFINITY);
        for (int64_t l = 0; l < L; ++l) {
            const int64_t w = ws[l], h = hs[l], wp = FN(round_up)(w), nr = h + K - 1;
            const T *sl = sm + row0[l] * C;
            T *ol = om + row0[l] * C;
            int64_t i0 = -st, i1 = h - st; /* the rows of buf that hold level rows */
            i0 = i0 < 0 ? 0 : (i0 > nr ? nr : i0);
            i1 = i1 < i0 ? i0 : (i1 > nr ? nr : i1);
            FN(fill)(buf, i0 * wp, -INFINITY);
            FN(fill)(buf + i1 * wp, (nr - i1) * wp, -INFINITY);
            for (int64_t i = i0; i < i1; ++i) {
                memcpy(buf + i * wp, sl + (i + st) * C, sizeof(T) * (size_t)w);
                FN(fill)(buf + i * wp + w, wp - w, -INFINITY);
            }
            FN(fill)(mx, wp, -INFINITY);
            FN(fill)(mn, wp, INFINITY);
            for (int64_t y = 0; y < h; ++y) {
                const T *in = sl + y * C;
                int64_t c = 0;
                for (; c + NV <= w; c += NV) {
                    const VEC v = FN(vmax)(FN(vload)(in + c), FN(vload)(mx + c));
                    memcpy(mx + c, &v, sizeof v);
                }
                for (; c < w; ++c) mx[c] = in[c] > mx[c] ? in[c] : mx[c];
            }
            for (int64_t y = 0; y < h; ++y) {
                for (int64_t c = 0; c < wp; c += NV) {
                    const VEC v = FN(block_max)(buf + y * wp + c, wp, pn, K);
                    memcpy(ob + c, &v, sizeof v);
                    const VEC m = FN(vmin)(v, FN(vload)(mn + c));
                    memcpy(mn + c, &m, sizeof m);
                }
                memcpy(ol + y * C, ob, sizeof(T) * (size_t)w);
            }
            for (int64_t c = 0; c < w; ++c) {
                const T thr = FN(threshold)(mx[c], q_out, convex, eps8);
                if (!(mn[c] <= thr)) continue;
                for (int64_t y = 0; y < h; ++y) {
                    if (ol[y * C + c] <= thr) {
                        ol[y * C + c] = FN(exhaustive)(sl + c, C, h, y, off[n], a[n], b[n]);
                        ++nf;
                    }
                }
            }
            T *cx = cmax + (n * L + l) * C;
            memcpy(cx, mx, sizeof(T) * (size_t)w);
            FN(fill)(cx + w, C - w, -INFINITY);
        }
        nfall[n] = nf;
    }
    free(buf), free(mx), free(mn), free(ob), free(pn);
    return 0;
}

#undef VEC
#undef IVEC
#undef NV
#undef FN
#undef CAT
#undef CAT_
