/* The lifting step's per-sphere evidence cost (kinematics/lifting.py, _sphere_cost) in one pass.
 *
 * For every sphere (centre c, radius r) of frame b: project through the pinhole camera, read
 * the observed depth D at the rounded pixel, and score e = D - z_front (free space in front of
 * the surface, occlusion behind it, a reward on it; holes, background and off-image pixels
 * fixed costs). The same float operations in the same order as the tensor code (compiled
 * with -ffp-contract=off: no fused multiply-add); exp is the C library's, which may differ from
 * torch's vectorised exp in the last bit.
 */
#include <math.h>
#include <stdint.h>

/* st: free_cap, free_scale, occluded_weight, occluded_free, surface_bonus, tolerance,
 * hole_cost, background_cost; cam: fx, fy, cx, cy */
#define SPHERE_COST(NAME, T, EXP)                                                               \
int NAME(const T *c, const T *r, int64_t B, int64_t n, const T *depth, const uint8_t *mask,   \
         int64_t H, int64_t W, const double *cam, const double *st, const uint8_t *hidden,      \
         T *out)                                                                                \
{                                                                                               \
    const T fx = (T)cam[0], fy = (T)cam[1], cx = (T)cam[2], cy = (T)cam[3];                     \
    const T free_cap = (T)st[0], free_scale = (T)st[1], occ_w = (T)st[2], occ_free = (T)st[3];  \
    const T bonus = (T)st[4], tol = (T)st[5], hole = (T)st[6], bg = (T)st[7];                   \
    for (int64_t b = 0; b < B; ++b) {                                                           \
        const T *D0 = depth + b * H * W;                                                        \
        const uint8_t *M0 = mask ? mask + b * H * W : 0;                                        \
        for (int64_t i = b * n; i < (b + 1) * n; ++i) {                                         \
            T x = c[3 * i], y = c[3 * i + 1], z = c[3 * i + 2], rad = r[i];                     \
            if (!(isfinite(x) && isfinite(y) && isfinite(z) && isfinite(rad))) {                \
                out[i] = (T)0;                                                                  \
                continue;                                                                       \
            }                                                                                   \
            int front = z > 0;                                                                  \
            T zs = front ? z : (T)1;                                                            \
            T u = fx * x / zs + cx, v = fy * y / zs + cy;                                       \
            T ur = nearbyint(u), vr = nearbyint(v);                                             \
            if (!(front && ur >= 0 && ur <= (T)(W - 1) && vr >= 0 && vr <= (T)(H - 1))) {       \
                out[i] = hole;                                                                  \
                continue;                                                                       \
            }                                                                                   \
            int64_t p = (int64_t)vr * W + (int64_t)ur;                                          \
            T d = D0[p];                                                                        \
            if (!(d > 0)) {                                                                     \
                out[i] = hole;                                                                  \
                continue;                                                                       \
            }                                                                                   \
            if (M0 && !M0[p]) {                                                                 \
                out[i] = bg;                                                                    \
                continue;                                                                       \
            }                                                                                   \
            T nrm = sqrt(x * x + y * y + z * z);                                                \
            T zf = z * ((T)1 - rad / nrm);                                                      \
            T e = d - zf;                                                                       \
            T fr = e < 0 ? (T)0 : e;                                                            \
            fr = (fr > free_cap ? free_cap : fr) / free_scale;                                  \
            T oc = -e - occ_free;                                                               \
            oc = oc < 0 ? (T)0 : oc;                                                            \
            oc = occ_w * (oc > free_cap ? free_cap : oc) / free_scale;                          \
            if (hidden && hidden[i]) oc = (T)0;                                                 \
            T q = e / tol;                                                                      \
            out[i] = fr + oc - bonus * EXP((T)-0.5 * (q * q));                                  \
        }                                                                                       \
    }                                                                                           \
    return 0;                                                                                   \
}

SPHERE_COST(sphere_cost_f32, float, expf)
SPHERE_COST(sphere_cost_f64, double, exp)

/* The polisphere collision test as a cost (lifting._penetration): per candidate of frame b,
 * the sum over its S spheres of the deepest overlap with the frame's T torso spheres beyond
 * margin, / 50. The distance is computed directly (torch's cdist uses a matrix-product form:
 * last-bit differences). */
#define PENETRATION(NAME, T, SQRT)                                                              \
int NAME(const T *c, const T *r, int64_t B, int64_t K, int64_t S, const T *tc, const T *tr,    \
         int64_t NT, double margin, T *out)                                                     \
{                                                                                               \
    const T m = (T)margin;                                                                      \
    for (int64_t b = 0; b < B; ++b) {                                                           \
        const T *tcb = tc + b * NT * 3, *trb = tr + b * NT;                                     \
        for (int64_t k = 0; k < K; ++k) {                                                       \
            T total = 0;                                                                        \
            for (int64_t s = 0; s < S; ++s) {                                                   \
                int64_t i = (b * K + k) * S + s;                                                \
                T x = c[3 * i], y = c[3 * i + 1], z = c[3 * i + 2], best = 0;                   \
                for (int64_t t = 0; t < NT; ++t) {                                              \
                    T dx = x - tcb[3 * t], dy = y - tcb[3 * t + 1], dz = z - tcb[3 * t + 2];    \
                    T p = r[i] + trb[t] - m - SQRT(dx * dx + dy * dy + dz * dz);                \
                    if (p > best) best = p;                                                     \
                }                                                                               \
                total += best;                                                                  \
            }                                                                                   \
            out[b * K + k] = total / (T)50;                                                     \
        }                                                                                       \
    }                                                                                           \
    return 0;                                                                                   \
}

PENETRATION(penetration_f32, float, sqrtf)
PENETRATION(penetration_f64, double, sqrt)
