/* Map AP's inner loops in C (genad_eval/map_kernels.py calls them through ctypes and has the numpy code that
   gives the same values). Every arithmetic operation is the IEEE operation that numpy performs, in numpy's
   order; the build contracts no multiply and add into an FMA and uses no fast-math, so the results are bit
   for bit numpy's. The inputs are finite (the reader bounds every coordinate). */
#include <stdint.h>

/* Each point's nearest point of the other polyline, for k pairs of polylines p (k, n, 2) and g (k, m, 2), both
   C-contiguous float64: with d = (px - gx) * (px - gx) + (py - gy) * (py - gy) (map_kernels.squared_distances),
     near_g (k, n), to_g (k, n): the index of each p point's nearest g point (the first at the minimum, as
                                 numpy's argmin) and that squared distance;
     near_p (k, m), to_p (k, m): the same for each g point over the p points. */
void nearest_points(const double *p, const double *g, int64_t k, int64_t n, int64_t m,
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
                double dx = px - gi[2 * b];
                double dy = py - gi[2 * b + 1];
                double d = dx * dx;
                double e = dy * dy;
                d = d + e;
                if (b == 0 || d < best) { best = d; at = b; }
                if (a == 0 || d < tp[b]) { tp[b] = d; np_[b] = a; }
            }
            tg[a] = best;
            ng[a] = at;
        }
    }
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
