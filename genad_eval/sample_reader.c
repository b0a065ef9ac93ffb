/* The compiled reader of one sample's JSON text (genad_eval/compiled_reader.py loads it with ctypes).

   read_sample() parses the value of one member of `results` -- {"plan": ..., "agents": [...], "map": [...]} --
   and writes its numbers straight into arrays, or declines (returns 0) wherever the text is anything but
   valid JSON of exactly that structure in its usual form; the caller then takes the next route (the skeleton
   reader, then the plain route), which gives the same arrays or the error message. So it never accepts a
   text that the plain route refuses or reads differently.

   Accepted: JSON whitespace anywhere between tokens; the entry's keys "plan", "agents", "map" (at least one,
   each at most once, any order); an agent's keys center, size, yaw, velocity, label, score, trajectories,
   trajectory_scores (each exactly once) and attribute (at most once), in any order; a map element's label,
   score and points (each exactly once), in any order; labels and attributes from the given vocabularies.
   Declined: an escape (backslash) or a control character in a string, any other key or repeated key, null,
   true, false, empty lists of agents, elements, modes or points, a number of trajectory scores other than the
   number of modes, more than 18 digits in an integer, a number longer than 100 000 characters, and every
   text that is not JSON.

   Numbers: the JSON grammar exactly (-?(0|[1-9][0-9]*)(.[0-9]+)?([eE][+-]?[0-9]+)?). An integer token
   becomes the double nearest to it (what float(int) gives: "-0" is +0.0); a token with a fraction or an
   exponent becomes the correctly rounded double (IEEE round to nearest, ties to even; "-0.0" is -0.0), as
   orjson reads it:
     * m < 2^53 significant digits and |e| <= 22: m * 10^e or m / 10^-e, one IEEE operation on exact operands;
     * m < 2^64, |e| <= 27 and an x87 long double (64-bit significand): the same in long double (one rounding
       to 64 bits, exact operands) and then to double; the two roundings agree unless the long double result
       lies exactly halfway between two doubles, which goes to strtod;
     * anything else: the C library's strtod (correctly rounded in glibc), in the "C" locale only.
   Values out of range (inf) and bounds are checked by the caller. The digits of a fraction after a non-zero
   integer part are read eight at a time where they are (SWAR, little-endian only; the same value as one by one). */
#include <float.h>
#include <locale.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define NUM_STEPS 6

typedef struct {
    const unsigned char *p, *end;
    int ok;
} Cursor;

typedef struct {            /* one vocabulary: count names, name i at names + starts[i], lengths[i] bytes */
    const char *names;
    const int64_t *starts, *lengths;
    int64_t count;
} Vocab;

typedef struct {            /* where read_sample writes (capacities in elements) */
    double *plan;                           /* 12 */
    double *center, *size, *velocity;       /* 3, 3, 2 per agent */
    double *yaw, *score;                    /* 1 per agent */
    int64_t *label, *attribute, *modes;     /* 1 per agent */
    double *traj, *traj_scores;             /* 12 per mode, 1 per mode */
    int64_t *map_label, *map_count;         /* 1 per element */
    double *map_score, *points;             /* 1 per element, 2 per point */
    int64_t agent_cap, mode_cap, element_cap, point_cap;
    /* out: agents, modes, elements, points, and which sections were present (bit 0 plan, 1 agents, 2 map) */
    int64_t agents, total_modes, elements, total_points, sections;
} Out;

static double P10[23];
static int ready = 0;
#if LDBL_MANT_DIG == 64
static long double LP10[28];
#endif

static void init_tables(void) {
    double d = 1.0;
    for (int i = 0; i < 23; i++) { P10[i] = d; d *= 10.0; }
#if LDBL_MANT_DIG == 64
    long double l = 1.0L;
    for (int i = 0; i < 28; i++) { LP10[i] = l; l *= 10.0L; }
#endif
    ready = 1;
}

static inline void skip_ws(Cursor *c) {
    while (c->p < c->end && (*c->p == ' ' || *c->p == '\n' || *c->p == '\r' || *c->p == '\t')) c->p++;
}

static inline int expect(Cursor *c, unsigned char ch) {
    skip_ws(c);
    if (c->p < c->end && *c->p == ch) { c->p++; return 1; }
    c->ok = 0;
    return 0;
}

/* The next non-space byte is ch: consume it and return 1; else 0 (nothing consumed, no error). */
static inline int accept(Cursor *c, unsigned char ch) {
    skip_ws(c);
    if (c->p < c->end && *c->p == ch) { c->p++; return 1; }
    return 0;
}

/* A string without escapes or control characters: its bytes [*s, *s + *n). */
static int read_string(Cursor *c, const unsigned char **s, size_t *n) {
    if (!expect(c, '"')) return 0;
    const unsigned char *start = c->p;
    while (c->p < c->end && *c->p != '"') {
        if (*c->p == '\\' || *c->p < 0x20) { c->ok = 0; return 0; }
        c->p++;
    }
    if (c->p >= c->end) { c->ok = 0; return 0; }
    *s = start;
    *n = (size_t)(c->p - start);
    c->p++;
    return 1;
}

static int64_t lookup(const Vocab *v, const unsigned char *s, size_t n) {
    for (int64_t i = 0; i < v->count; i++)
        if ((size_t)v->lengths[i] == n && memcmp(v->names + v->starts[i], s, n) == 0) return i;
    return -1;
}

static double slow_double(const unsigned char *s, size_t n, Cursor *c) {
    char small[80], *buf = small;
    const struct lconv *lc = localeconv();
    if (n > 100000 || !lc || !lc->decimal_point || strcmp(lc->decimal_point, ".") != 0) { c->ok = 0; return 0.0; }
    if (n >= sizeof small && !(buf = malloc(n + 1))) { c->ok = 0; return 0.0; }
    memcpy(buf, s, n);
    buf[n] = 0;
    char *stop = NULL;
    double v = strtod(buf, &stop);
    if (stop != buf + n) c->ok = 0;
    if (buf != small) free(buf);
    return v;
}

#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__
#define SWAR 1
/* Eight ASCII digits at once (little-endian; the technique of Lemire's fast_float): whether the 8 bytes are
   all '0'..'9', and their value. */
static inline int eight_digits(const unsigned char *p, uint64_t *value) {
    uint64_t v;
    memcpy(&v, p, 8);
    if ((((v + 0x4646464646464646ULL) | (v - 0x3030303030303030ULL)) & 0x8080808080808080ULL) != 0) return 0;
    v -= 0x3030303030303030ULL;
    v = (v * 10) + (v >> 8);
    v = (((v & 0x000000FF000000FFULL) * 0x000F424000000064ULL) +
         (((v >> 16) & 0x000000FF000000FFULL) * 0x0000271000000001ULL)) >> 32;
    *value = v;
    return 1;
}
#else
#define SWAR 0
#endif

/* One JSON number (grammar and value: the file's comment). */
static double read_number(Cursor *c) {
    skip_ws(c);
    const unsigned char *s = c->p, *p = c->p, *end = c->end;
    int negative = 0, is_float = 0;
    uint64_t m = 0;
    int digits = 0;              /* significant digits in m (leading zeros not counted) */
    int dropped = 0;             /* significant digits beyond 19: the value is left to strtod */
    int64_t frac = 0, exp = 0;
    if (p < end && *p == '-') { negative = 1; p++; }
    if (p >= end) { c->ok = 0; return 0.0; }
    if (*p == '0') {
        p++;
    } else if (*p >= '1' && *p <= '9') {
        while (p < end && *p >= '0' && *p <= '9') {
            if (digits < 19) { m = m * 10 + (uint64_t)(*p - '0'); digits++; } else { dropped++; }
            p++;
        }
    } else { c->ok = 0; return 0.0; }
    if (p < end && *p == '.') {
        is_float = 1;
        p++;
        if (p >= end || *p < '0' || *p > '9') { c->ok = 0; return 0.0; }
#if SWAR
        uint64_t eight;
        while (m != 0 && digits <= 11 && end - p >= 8 && eight_digits(p, &eight)) {   /* m < 10^19 */
            m = m * 100000000ULL + eight;
            digits += 8;
            frac += 8;
            p += 8;
        }
#endif
        while (p < end && *p >= '0' && *p <= '9') {
            if (m == 0 && *p == '0') { frac++; }                    /* a leading zero of the digits */
            else if (digits < 19) { m = m * 10 + (uint64_t)(*p - '0'); digits++; frac++; }
            else { dropped++; }
            p++;
        }
    }
    if (p < end && (*p == 'e' || *p == 'E')) {
        is_float = 1;
        p++;
        int eneg = 0;
        if (p < end && (*p == '+' || *p == '-')) { eneg = *p == '-'; p++; }
        if (p >= end || *p < '0' || *p > '9') { c->ok = 0; return 0.0; }
        while (p < end && *p >= '0' && *p <= '9') {
            if (exp < 100000) exp = exp * 10 + (*p - '0');
            p++;
        }
        if (eneg) exp = -exp;
    }
    c->p = p;
    size_t n = (size_t)(p - s);
    if (!is_float) {                         /* an integer: float(int) */
        if (dropped || digits > 18) { c->ok = 0; return 0.0; }
        int64_t v = negative ? -(int64_t)m : (int64_t)m;
        return (double)v;
    }
    if (dropped) return slow_double(s, n, c);
    if (m == 0) return negative ? -0.0 : 0.0;
    int64_t e10 = exp - frac;
    double v;
    if (m < ((uint64_t)1 << 53) && e10 >= -22 && e10 <= 22) {
        double dm = (double)m;
        v = e10 >= 0 ? dm * P10[e10] : dm / P10[-e10];
        return negative ? -v : v;
    }
#if LDBL_MANT_DIG == 64
    if (e10 >= -27 && e10 <= 27) {
        long double lm = (long double)m;
        volatile long double q = e10 >= 0 ? lm * LP10[e10] : lm / LP10[-e10];
        long double qq = q;
        uint64_t significand;
        memcpy(&significand, &qq, sizeof significand);           /* x87: the low 8 bytes */
        if ((significand & 0x7FF) != 0x400) {                    /* not halfway between two doubles */
            v = (double)qq;
            return negative ? -v : v;
        }
    }
#endif
    return slow_double(s, n, c);
}

/* [x0, x1, ..., x(k-1)] into out. */
static void read_fixed(Cursor *c, double *out, int k) {
    if (!expect(c, '[')) return;
    for (int i = 0; i < k; i++) {
        if (i && !expect(c, ',')) return;
        out[i] = read_number(c);
        if (!c->ok) return;
    }
    expect(c, ']');
}

/* [[x, y], ...] of at least one pair (exactly `exact` pairs where exact > 0) into out: the number of pairs. */
static int64_t read_pairs(Cursor *c, double *out, int64_t cap, int exact) {
    int64_t n = 0;
    if (!expect(c, '[')) return 0;
    do {
        if (n >= cap || (exact && n >= exact)) { c->ok = 0; return 0; }
        read_fixed(c, out + 2 * n, 2);
        if (!c->ok) return 0;
        n++;
    } while (accept(c, ','));
    if (!expect(c, ']')) return 0;
    if (exact && n != exact) { c->ok = 0; return 0; }
    return n;
}

/* An object's key among `keys`: its index, or -1 (c->ok cleared) for any other key. */
static int read_key(Cursor *c, const char *const *keys, int count) {
    const unsigned char *s;
    size_t n;
    if (!read_string(c, &s, &n)) return -1;
    if (!expect(c, ':')) return -1;
    for (int i = 0; i < count; i++)
        if (strlen(keys[i]) == n && memcmp(keys[i], s, n) == 0) return i;
    c->ok = 0;
    return -1;
}

enum { A_CENTER, A_SIZE, A_YAW, A_VELOCITY, A_LABEL, A_SCORE, A_TRAJ, A_TRAJ_SCORES, A_ATTRIBUTE, A_KEYS };
static const char *const AGENT_KEYS[A_KEYS] = {"center", "size", "yaw", "velocity", "label", "score",
                                               "trajectories", "trajectory_scores", "attribute"};

static void read_agent(Cursor *c, Out *o, const Vocab *labels, const Vocab *attributes) {
    int64_t k = o->agents;
    if (k >= o->agent_cap) { c->ok = 0; return; }
    unsigned seen = 0;
    int64_t modes = -1, scores = -1, mode0 = o->total_modes;
    int64_t score0 = -1;
    o->attribute[k] = -1;
    if (!expect(c, '{')) return;
    do {
        int key = read_key(c, AGENT_KEYS, A_KEYS);
        if (!c->ok || (seen >> key) & 1u) { c->ok = 0; return; }
        seen |= 1u << key;
        const unsigned char *s;
        size_t n;
        switch (key) {
        case A_CENTER: read_fixed(c, o->center + 3 * k, 3); break;
        case A_SIZE: read_fixed(c, o->size + 3 * k, 3); break;
        case A_VELOCITY: read_fixed(c, o->velocity + 2 * k, 2); break;
        case A_YAW: o->yaw[k] = read_number(c); break;
        case A_SCORE: o->score[k] = read_number(c); break;
        case A_LABEL:
        case A_ATTRIBUTE: {
            if (!read_string(c, &s, &n)) return;
            int64_t id = lookup(key == A_LABEL ? labels : attributes, s, n);
            if (id < 0) { c->ok = 0; return; }
            (key == A_LABEL ? o->label : o->attribute)[k] = id;
            break;
        }
        case A_TRAJ: {               /* the modes go after those written so far (the scores may come first) */
            int64_t first = scores >= 0 ? mode0 : o->total_modes;
            int64_t i = 0;
            if (!expect(c, '[')) return;
            do {
                if (first + i >= o->mode_cap) { c->ok = 0; return; }
                read_pairs(c, o->traj + 12 * (first + i), NUM_STEPS, NUM_STEPS);
                if (!c->ok) return;
                i++;
            } while (accept(c, ','));
            if (!expect(c, ']')) return;
            modes = i;
            break;
        }
        case A_TRAJ_SCORES: {
            int64_t i = 0;
            score0 = mode0;
            if (!expect(c, '[')) return;
            do {
                if (score0 + i >= o->mode_cap) { c->ok = 0; return; }
                o->traj_scores[score0 + i] = read_number(c);
                if (!c->ok) return;
                i++;
            } while (accept(c, ','));
            if (!expect(c, ']')) return;
            scores = i;
            break;
        }
        }
        if (!c->ok) return;
    } while (accept(c, ','));
    if (!expect(c, '}')) return;
    if ((seen & ((1u << A_ATTRIBUTE) - 1)) != (1u << A_ATTRIBUTE) - 1 || modes != scores) { c->ok = 0; return; }
    o->modes[k] = modes;
    o->total_modes = mode0 + modes;
    o->agents = k + 1;
}

enum { E_LABEL, E_SCORE, E_POINTS, E_KEYS };
static const char *const ELEMENT_KEYS[E_KEYS] = {"label", "score", "points"};

static void read_element(Cursor *c, Out *o, const Vocab *map_labels) {
    int64_t k = o->elements;
    if (k >= o->element_cap) { c->ok = 0; return; }
    unsigned seen = 0;
    if (!expect(c, '{')) return;
    do {
        int key = read_key(c, ELEMENT_KEYS, E_KEYS);
        if (!c->ok || (seen >> key) & 1u) { c->ok = 0; return; }
        seen |= 1u << key;
        if (key == E_LABEL) {
            const unsigned char *s;
            size_t n;
            if (!read_string(c, &s, &n)) return;
            int64_t id = lookup(map_labels, s, n);
            if (id < 0) { c->ok = 0; return; }
            o->map_label[k] = id;
        } else if (key == E_SCORE) {
            o->map_score[k] = read_number(c);
        } else {
            int64_t n = read_pairs(c, o->points + 2 * o->total_points, o->point_cap - o->total_points, 0);
            if (!c->ok) return;
            o->map_count[k] = n;
        }
        if (!c->ok) return;
    } while (accept(c, ','));
    if (!expect(c, '}')) return;
    if (seen != 7u) { c->ok = 0; return; }
    o->total_points += o->map_count[k];
    o->elements = k + 1;
}

enum { S_PLAN, S_AGENTS, S_MAP, S_KEYS };
static const char *const SECTION_KEYS[S_KEYS] = {"plan", "agents", "map"};

/* 1: read into `o`; 0: declined (the caller takes the next route). */
int read_sample(const unsigned char *text, int64_t length, Out *o, const Vocab *labels, const Vocab *attributes,
                const Vocab *map_labels) {
    if (!ready) init_tables();
    Cursor cur = {text, text + length, 1}, *c = &cur;
    unsigned seen = 0;
    o->agents = o->total_modes = o->elements = o->total_points = 0;
    if (!expect(c, '{')) return 0;
    do {
        int key = read_key(c, SECTION_KEYS, S_KEYS);
        if (!c->ok || (seen >> key) & 1u) return 0;
        seen |= 1u << key;
        if (key == S_PLAN) {
            read_pairs(c, o->plan, NUM_STEPS, NUM_STEPS);
        } else if (key == S_AGENTS) {
            if (!expect(c, '[')) return 0;
            do { read_agent(c, o, labels, attributes); } while (c->ok && accept(c, ','));
            if (c->ok) expect(c, ']');
        } else {
            if (!expect(c, '[')) return 0;
            do { read_element(c, o, map_labels); } while (c->ok && accept(c, ','));
            if (c->ok) expect(c, ']');
        }
        if (!c->ok) return 0;
    } while (accept(c, ','));
    if (!expect(c, '}')) return 0;
    skip_ws(c);
    if (c->p != c->end) return 0;
    o->sections = seen;
    return 1;
}
