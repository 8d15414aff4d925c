/* E2E protection of the abs-rig contract's frames (AUTOSAR E2E profile 11, DataIDMode
 * BOTH): byte 0 = CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF) over the frame's
 * 16-bit data ID (low byte first) and bytes 1..7; bits 8..11 = counter 0..14.
 * Data IDs per frame: abs_rig_e2e_ids.h, generated from the DBC. */
#ifndef ABS_RIG_E2E_H
#define ABS_RIG_E2E_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "abs_rig_e2e_ids.h"

#ifdef __cplusplus
extern "C" {
#endif

/* CRC of a frame of `length` bytes (byte 0, the CRC itself, is not covered). */
uint8_t abs_rig_e2e_crc8(uint16_t data_id, const uint8_t *frame, size_t length);

/* Write the CRC into byte 0 of a packed frame. */
void abs_rig_e2e_protect(uint16_t data_id, uint8_t *frame, size_t length);

bool abs_rig_e2e_crc_ok(uint16_t data_id, const uint8_t *frame, size_t length);

#ifdef __cplusplus
}
#endif

#endif
