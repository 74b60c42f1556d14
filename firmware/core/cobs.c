#include "cobs.h"

size_t cobs_encode(const uint8_t *src, size_t len, uint8_t *dst, size_t dst_cap)
{
    size_t read = 0;
    size_t write = 1;
    size_t code_pos = 0;
    uint8_t code = 1;

    if (dst_cap < COBS_MAX_ENCODED(len)) {
        return 0;
    }
    while (read < len) {
        if (src[read] == 0u) {
            dst[code_pos] = code;
            code_pos = write++;
            code = 1;
        } else {
            dst[write++] = src[read];
            code++;
            if (code == 0xFFu) {
                dst[code_pos] = code;
                code_pos = write++;
                code = 1;
            }
        }
        read++;
    }
    dst[code_pos] = code;
    return write;
}

long cobs_decode(const uint8_t *src, size_t len, uint8_t *dst, size_t dst_cap)
{
    size_t read = 0;
    size_t write = 0;

    while (read < len) {
        uint8_t code = src[read];
        uint8_t i;
        if (code == 0u) {
            return -1;
        }
        read++;
        for (i = 1; i < code; i++) {
            if (read >= len || src[read] == 0u || write >= dst_cap) {
                return -1;
            }
            dst[write++] = src[read++];
        }
        /* A code below 0xFF marks a zero, unless it ends the frame. */
        if (code != 0xFFu && read < len) {
            if (write >= dst_cap) {
                return -1;
            }
            dst[write++] = 0u;
        }
    }
    return (long)write;
}
