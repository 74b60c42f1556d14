/* Consistent Overhead Byte Stuffing (Cheshire & Baker 1999): a frame never contains
 * 0x00, so 0x00 delimits frames on the wire and a receiver resynchronises at the next
 * 0x00 after any garbage. */
#ifndef HAMLAB_COBS_H
#define HAMLAB_COBS_H

#include <stddef.h>
#include <stdint.h>

/* Worst-case encoded size of n bytes (without the 0x00 delimiter). */
#define COBS_MAX_ENCODED(n) ((n) + ((n) / 254u) + 1u)

/* Encode src[0..len) into dst (capacity dst_cap). Returns the encoded length, or 0 if
 * dst is too small. Does not append the delimiter. */
size_t cobs_encode(const uint8_t *src, size_t len, uint8_t *dst, size_t dst_cap);

/* Decode src[0..len) (no delimiter) into dst. Returns the decoded length, or -1 if the
 * input is malformed (a zero byte, a code running past the end) or dst is too small. */
long cobs_decode(const uint8_t *src, size_t len, uint8_t *dst, size_t dst_cap);

#endif
