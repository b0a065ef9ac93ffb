/* Map AP's inner loops in C (genad_eval/map_kernels.py calls them through ctypes and has the numpy code that
   gives the same values). Every arithmetic operation is the IEEE operation that numpy performs, in numpy's
   order; the build contracts no multiply and add into an FMA and uses no fast-math, so the results are bit
   for bit numpy's. The inputs are finite (the reader bounds every coordinate). */
#include <stdint.h>

/* Each point's nearest point of the other polyline, for k pairs of polylines p (k, n, 2) and g (k, m, 2), both
   C-contiguous float64: with d = (px - gx) * (px - gx) + (py - gy) * (py - gy) (map_kernels.squared_distances),
     near_g (k, n), to_g (k, n): the index of each p point's nearest g point (the first at the minimum, as
                                 numpy's argmin) and that squared distance;
     near_p (k, m), to_p (k, m): the same for each g point over the p points.
   Every d is the same IEEE expression whichever route computes it, and a minimum and the first index at it do
   not depend on the order in which the d are visited, so the AVX2 route (2 p points × 4 g points at a time, each
   lane keeping its first index at its minimum, the lanes joined by value then index; each column sees the p
   points in order) gives the scalar route's results bit for bit; it is used where the CPU has AVX2 (no FMA:
   the build does not contract). */
/* (px - gx)² + (py - gy)², as numpy computes it: dx·dx and dy·dy, then their sum (no FMA: the build does not
   contract). */
static inline double squared_distance(double px, double py, double gx, double gy) {
    double dx = px - gx;
    double dy = py - gy;
    double d = dx * dx;
    double e = dy * dy;
    return d + e;
}

static void nearest_points_scalar(const double *p, const double *g, int64_t k, int64_t n, int64_t m,
                                  int64_t *near_g, double *to_g, int64_t *near_p, double *to_p) {
    for (int64_t i = 0; i < k; i++) {
        const double *pi = p + 2 * n * i, *gi = g + 2 * m * i;
        int64_t *ng = near_g + n * i, *np_ = near_p + m * i;
        double *tg = to_g + n * i, *tp = to_p + m * i;
        for (int64_t a = 0; a < n; a++) {
            const double px = pi[2 * a], py = pi[2 * a + 1];
            double best = 0.0;
            int64_t at = 0;
            for (int64_t b = 0; b < m; b++) {
                double d = squared_distance(px, py, gi[2 * b], gi[2 * b + 1]);
                if (b == 0 || d < best) { best = d; at = b; }
                if (a == 0 || d < tp[b]) { tp[b] = d; np_[b] = a; }
            }
            tg[a] = best;
            ng[a] = at;
        }
    }
}

#if defined(__GNUC__) && defined(__x86_64__)
#include <immintrin.h>
#include <stdlib.h>

/* The smallest of 4 lanes' minima and the first index at it (each lane holds the first index at its own
   minimum); inf and index 0 when no lane has a value yet. */
__attribute__((target("avx2")))
static double lanes_min(__m256d value, __m256d index, int64_t *at) {
    double v[4];
    int64_t i[4];
    _mm256_storeu_pd(v, value);
    _mm256_storeu_pd((double *)i, index);
    double best = __builtin_inf();
    *at = 0;
    for (int l = 0; l < 4; l++)
        if (v[l] < best || (v[l] == best && i[l] < *at)) { best = v[l]; *at = i[l]; }
    return best;
}

__attribute__((target("avx2")))
static int nearest_points_avx2(const double *p, const double *g, int64_t k, int64_t n, int64_t m,
                               int64_t *near_g, double *to_g, int64_t *near_p, double *to_p) {
    double *gx = malloc(sizeof(double) * (size_t)(2 * m + 8));
    if (gx == NULL) return 0;
    double *gy = gx + m + 4;
    const int64_t m4 = m - m % 4;
    const double inf = __builtin_inf();
    for (int64_t i = 0; i < k; i++) {
        const double *pi = p + 2 * n * i, *gi = g + 2 * m * i;
        int64_t *ng = near_g + n * i, *np_ = near_p + m * i;
        double *tg = to_g + n * i, *tp = to_p + m * i;
        for (int64_t b = 0; b < m; b++) {
            gx[b] = gi[2 * b];
            gy[b] = gi[2 * b + 1];
            tp[b] = inf;                       /* every d is finite, so the first row sets every column */
            np_[b] = 0;
        }
        int64_t a = 0;
        for (; a + 1 < n; a += 2) {            /* two p points at a time: the columns see a, then a + 1 */
            const double px0 = pi[2 * a], py0 = pi[2 * a + 1], px1 = pi[2 * a + 2], py1 = pi[2 * a + 3];
            const __m256d vx0 = _mm256_set1_pd(px0), vy0 = _mm256_set1_pd(py0);
            const __m256d vx1 = _mm256_set1_pd(px1), vy1 = _mm256_set1_pd(py1);
            const __m256d va0 = _mm256_castsi256_pd(_mm256_set1_epi64x(a));
            const __m256d va1 = _mm256_castsi256_pd(_mm256_set1_epi64x(a + 1));
            __m256d vbest0 = _mm256_set1_pd(inf), vbest1 = vbest0;
            __m256d vat0 = _mm256_setzero_pd(), vat1 = vat0;
            __m256i vb = _mm256_setr_epi64x(0, 1, 2, 3);
            const __m256i four = _mm256_set1_epi64x(4);
            for (int64_t b = 0; b < m4; b += 4) {
                const __m256d x = _mm256_loadu_pd(gx + b), y = _mm256_loadu_pd(gy + b);
                const __m256d bi = _mm256_castsi256_pd(vb);
                __m256d dx = _mm256_sub_pd(vx0, x);
                __m256d dy = _mm256_sub_pd(vy0, y);
                __m256d d0 = _mm256_mul_pd(dx, dx);
                __m256d e = _mm256_mul_pd(dy, dy);
                d0 = _mm256_add_pd(d0, e);
                dx = _mm256_sub_pd(vx1, x);
                dy = _mm256_sub_pd(vy1, y);
                __m256d d1 = _mm256_mul_pd(dx, dx);
                e = _mm256_mul_pd(dy, dy);
                d1 = _mm256_add_pd(d1, e);
                __m256d lt = _mm256_cmp_pd(d0, vbest0, _CMP_LT_OQ);
                vbest0 = _mm256_blendv_pd(vbest0, d0, lt);
                vat0 = _mm256_blendv_pd(vat0, bi, lt);
                lt = _mm256_cmp_pd(d1, vbest1, _CMP_LT_OQ);
                vbest1 = _mm256_blendv_pd(vbest1, d1, lt);
                vat1 = _mm256_blendv_pd(vat1, bi, lt);
                vb = _mm256_add_epi64(vb, four);
                __m256d col = _mm256_loadu_pd(tp + b);
                __m256d ci = _mm256_loadu_pd((const double *)(np_ + b));
                lt = _mm256_cmp_pd(d0, col, _CMP_LT_OQ);
                col = _mm256_blendv_pd(col, d0, lt);
                ci = _mm256_blendv_pd(ci, va0, lt);
                lt = _mm256_cmp_pd(d1, col, _CMP_LT_OQ);
                col = _mm256_blendv_pd(col, d1, lt);
                ci = _mm256_blendv_pd(ci, va1, lt);
                _mm256_storeu_pd(tp + b, col);
                _mm256_storeu_pd((double *)(np_ + b), ci);
            }
            double best0 = lanes_min(vbest0, vat0, &ng[a]), best1 = lanes_min(vbest1, vat1, &ng[a + 1]);
            for (int64_t b = m4; b < m; b++) {
                double d = squared_distance(px0, py0, gx[b], gy[b]);
                if (d < best0) { best0 = d; ng[a] = b; }
                if (d < tp[b]) { tp[b] = d; np_[b] = a; }
                d = squared_distance(px1, py1, gx[b], gy[b]);
                if (d < best1) { best1 = d; ng[a + 1] = b; }
                if (d < tp[b]) { tp[b] = d; np_[b] = a + 1; }
            }
            tg[a] = best0;
            tg[a + 1] = best1;
        }
        for (; a < n; a++) {
            const double px = pi[2 * a], py = pi[2 * a + 1];
            const __m256d vx = _mm256_set1_pd(px), vy = _mm256_set1_pd(py);
            const __m256d va = _mm256_castsi256_pd(_mm256_set1_epi64x(a));
            __m256d vbest = _mm256_set1_pd(inf), vat = _mm256_setzero_pd();
            __m256i vb = _mm256_setr_epi64x(0, 1, 2, 3);
            const __m256i four = _mm256_set1_epi64x(4);
            for (int64_t b = 0; b < m4; b += 4) {
                __m256d dx = _mm256_sub_pd(vx, _mm256_loadu_pd(gx + b));
                __m256d dy = _mm256_sub_pd(vy, _mm256_loadu_pd(gy + b));
                __m256d d = _mm256_mul_pd(dx, dx);
                __m256d e = _mm256_mul_pd(dy, dy);
                d = _mm256_add_pd(d, e);
                __m256d lt = _mm256_cmp_pd(d, vbest, _CMP_LT_OQ);
                vbest = _mm256_blendv_pd(vbest, d, lt);
                vat = _mm256_blendv_pd(vat, _mm256_castsi256_pd(vb), lt);
                vb = _mm256_add_epi64(vb, four);
                __m256d col = _mm256_loadu_pd(tp + b);
                __m256d ltc = _mm256_cmp_pd(d, col, _CMP_LT_OQ);
                _mm256_storeu_pd(tp + b, _mm256_blendv_pd(col, d, ltc));
                __m256d ci = _mm256_loadu_pd((const double *)(np_ + b));
                _mm256_storeu_pd((double *)(np_ + b), _mm256_blendv_pd(ci, va, ltc));
            }
            double best = lanes_min(vbest, vat, &ng[a]);
            for (int64_t b = m4; b < m; b++) {
                double d = squared_distance(px, py, gx[b], gy[b]);
                if (d < best) { best = d; ng[a] = b; }
                if (d < tp[b]) { tp[b] = d; np_[b] = a; }
            }
            tg[a] = best;
        }
    }
    free(gx);
    return 1;
}
#endif

void nearest_points(const double *p, const double *g, int64_t k, int64_t n, int64_t m,
                    int64_t *near_g, double *to_g, int64_t *near_p, double *to_p) {
#if defined(__GNUC__) && defined(__x86_64__)
    __builtin_cpu_init();
    if (__builtin_cpu_supports("avx2") && nearest_points_avx2(p, g, k, n, m, near_g, to_g, near_p, to_p)) return;
#endif
    nearest_points_scalar(p, g, k, n, m, near_g, to_g, near_p, to_p);
}

/* Scalar route of nearest_points (tests compare the two). */
void nearest_points_plain(const double *p, const double *g, int64_t k, int64_t n, int64_t m,
                          int64_t *near_g, double *to_g, int64_t *near_p, double *to_p) {
    nearest_points_scalar(p, g, k, n, m, near_g, to_g, near_p, to_p);
}

/* genad_data.polylines.interpolate_at: out (L, n, 2) = the points at arc lengths targets (L, n) of L polylines
   stored one after another in pts (P, 2) with cumulative arc lengths axis (P,), polyline l starting at
   starts[l] with counts[l] vertices; idx (L, n): the vertex at or before each target, clipped here to the
   polyline's own segments. numpy's operations, element by element:
     i = clip(idx, lo, max(hi, lo)), nxt = min(i + 1, last), span = axis[nxt] - axis[i],
     frac = span > 0 ? (t - axis[i]) / span : 0, frac = clip(frac, 0, 1) (numpy's clip: -0.0 stays -0.0),
     out = pts[i] + (pts[nxt] - pts[i]) * frac. */
void interpolate_at(const double *pts, const double *axis, const double *targets, const int64_t *idx,
                    const int64_t *starts, const int64_t *counts, int64_t lines, int64_t n, double *out) {
    for (int64_t l = 0; l < lines; l++) {
        int64_t lo = starts[l], hi = starts[l] + counts[l] - 2, last = starts[l] + counts[l] - 1;
        if (hi < lo) hi = lo;
        for (int64_t j = 0; j < n; j++) {
            int64_t i = idx[l * n + j];
            if (i < lo) i = lo;
            if (i > hi) i = hi;
            int64_t nx = i + 1 < last ? i + 1 : last;
            double span = axis[nx] - axis[i];
            double frac = 0.0;
            if (span > 0.0) frac = (targets[l * n + j] - axis[i]) / span;
            frac = frac >= 0.0 ? frac : 0.0;
            frac = frac <= 1.0 ? frac : 1.0;
            double *o = out + 2 * (l * n + j);
            o[0] = pts[2 * i] + (pts[2 * nx] - pts[2 * i]) * frac;
            o[1] = pts[2 * i + 1] + (pts[2 * nx + 1] - pts[2 * i + 1]) * frac;
        }
    }
}
