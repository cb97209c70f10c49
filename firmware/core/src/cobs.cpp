#include "cobs.h"

namespace kobot {

size_t cobs_encode(const uint8_t* in, size_t len, uint8_t* out, size_t cap) {
    if (cap == 0) return 0;
    size_t code_at = 0;  // where the current block's code byte goes
    size_t n = 1;
    uint8_t code = 1;
    for (size_t i = 0; i < len; i++) {
        if (in[i] == 0) {
            out[code_at] = code;
            code_at = n++;
            code = 1;
        } else {
            if (n >= cap) return 0;
            out[n++] = in[i];
            if (++code == 0xFF) {  // a full block of 254 bytes: no implied zero after it
                out[code_at] = code;
                code_at = n++;
                code = 1;
            }
        }
        if (n > cap) return 0;
    }
    out[code_at] = code;
    return n;
}

int cobs_decode(const uint8_t* in, size_t len, uint8_t* out, size_t cap) {
    size_t i = 0, n = 0;
    while (i < len) {
        uint8_t code = in[i];
        if (code == 0) return -1;
        size_t end = i + code;
        if (end > len) return -1;
        for (size_t k = i + 1; k < end; k++) {
            if (in[k] == 0 || n >= cap) return -1;
            out[n++] = in[k];
        }
        i = end;
        if (i < len && code != 0xFF) {
            if (n >= cap) return -1;
            out[n++] = 0;
        }
    }
    return static_cast<int>(n);
}

}  // namespace kobot
