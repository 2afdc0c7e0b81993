/* Exact windowed 1-D passes of the packed distance transform (values only), CPU tensors.
 *
 * What dpm4d_torch.inference.distance_transform's values pass computes: for transform n (a
 * spring a d^2 + b d and an offset on one score map) and an output c of a line (a row for the
 * x pass, a column for the y pass) of one pyramid level,
 *
 *     out[n, c] = max_x  line[x] - q(d),   d = c + off - x,   x over the whole line,
 *
 * searched first in the window d in [dc - r, dc + r] around the spring's rest offset dc, then
 * certified line by line (a convex spring costs at least q_out outside the window, so an
 * output above max(line) - q_out is exact); the outputs the certificate cannot vouch for
 * are searched over their whole line. Each transform has its own window, the level bounds
 * are loop bounds (no padded copies of whole maps), every level of the canvas is done in one
 * call. Every candidate is computed with the tensor code's float operations (q as
 * (a*d)*d + b*d, then one subtraction; no contraction), so the values are the tensor code's
 * bit for bit.
 *
 * Canvas layout (PackedCanvas): maps are R x C, level l covers rows row0[l] .. row0[l]+h[l]-1
 * and columns 0 .. w[l]-1. Outputs outside every level are written -inf.
 *
 * The body, for float and for double, is window_dt_impl.h.
 *
 * Compiled at first use by dpm4d_torch.inference.native (cc -O3, no fast-math) and called
 * through ctypes on tensor data pointers; the caller splits maps [n0, n1) over threads.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

/* One register block: the CPU's own vector width (64 bytes with AVX-512: 16 floats, 8 doubles;
   32 with AVX; 16 otherwise). The window loop keeps a block of running maxima in vector
   registers and streams the K candidates through it; lines are copied into -inf padded
   buffers first so that no block needs a bounds test. Not wider than the hardware: GCC
   splits a wider vector's arithmetic into hardware vectors but lowers its comparisons lane
   by lane (a scalar compare per lane), which halved the kernel's speed on AVX2. The width
   changes no value: every output is one maximum, exact in any order. */
#if defined(__AVX512F__)
#define VBYTES 64
#include <immintrin.h>
#define HW_MAX_f32(v, a) _mm512_max_ps((__m512)(v), (__m512)(a))
#define HW_MAX_f64(v, a) _mm512_max_pd((__m512d)(v), (__m512d)(a))
#define HW_REDUCE_MAX_f32(v) _mm512_reduce_max_ps((__m512)(v))
#define HW_REDUCE_MAX_f64(v) _mm512_reduce_max_pd((__m512d)(v))
#define HW_REDUCE_MIN_f32(v) _mm512_reduce_min_ps((__m512)(v))
#define HW_REDUCE_MIN_f64(v) _mm512_reduce_min_pd((__m512d)(v))
#elif defined(__AVX__)
#define VBYTES 32
#include <immintrin.h>
#define HW_MAX_f32(v, a) _mm256_max_ps((__m256)(v), (__m256)(a))
#define HW_MAX_f64(v, a) _mm256_max_pd((__m256d)(v), (__m256d)(a))
#elif defined(__SSE2__)
#define VBYTES 16
#include <emmintrin.h>
#define HW_MAX_f32(v, a) _mm_max_ps((__m128)(v), (__m128)(a))
#define HW_MAX_f64(v, a) _mm_max_pd((__m128d)(v), (__m128d)(a))
#else
#define VBYTES 16
#endif

#define T float
#define I int32_t
#define SUF f32
#include "window_dt_impl.h"
#undef T
#undef I
#undef SUF

#define T double
#define I int64_t
#define SUF f64
#include "window_dt_impl.h"
#undef T
#undef I
#undef SUF
