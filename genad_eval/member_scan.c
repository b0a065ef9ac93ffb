/* The member scan of genad_eval/json_members.py (_members) in C: the same rule, byte for byte.

   next_member(buf, size, start, from, &key): the offset of the first '{' at or after `from` that opens an
   object-valued member of `results` -- the last non-space byte before it is a ':' at or after `start`, and the
   last non-space byte before that colon closes a string of exactly 32 lowercase hexadecimal digits ("<token>")
   -- with *key = the offset of that string's opening quote; -1 if there is none. JSON whitespace: space, tab,
   newline, carriage return. */
#include <stdint.h>
#include <string.h>

static int64_t last_non_space(const unsigned char *buf, int64_t end) {
    int64_t i = end - 1;
    while (i >= 0 && (buf[i] == ' ' || buf[i] == '\t' || buf[i] == '\n' || buf[i] == '\r')) i--;
    return i;
}

static int is_hex(unsigned char c) { return (c >= '0' && c <= '9') || (c >= 'a' && c <= 'f'); }

int64_t next_member(const unsigned char *buf, int64_t size, int64_t start, int64_t from, int64_t *key) {
    if (from < 0) from = 0;
    while (from < size) {
        const unsigned char *p = memchr(buf + from, '{', (size_t)(size - from));
        if (!p) return -1;
        int64_t brace = p - buf;
        int64_t colon = last_non_space(buf, brace);
        if (colon >= start && buf[colon] == ':') {
            int64_t j = last_non_space(buf, colon);
            if (j >= 33 && buf[j] == '"' && buf[j - 33] == '"') {
                int64_t i = j - 32;
                while (i < j && is_hex(buf[i])) i++;
                if (i == j) { *key = j - 33; return brace; }
            }
        }
        from = brace + 1;
    }
    return -1;
}
