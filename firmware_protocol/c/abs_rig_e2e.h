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

/* The receiver's classification of a frame (firmware_protocol/README.md, same values as
 * firmware_protocol.e2e.E2EStatus). Act only on OK and OK_SOME_LOST. */
typedef enum {
    ABS_RIG_E2E_OK = 0,
    ABS_RIG_E2E_REPEATED = 1,
    ABS_RIG_E2E_OK_SOME_LOST = 2,
    ABS_RIG_E2E_WRONG_SEQUENCE = 3,
    ABS_RIG_E2E_WRONG_CRC = 4,
    ABS_RIG_E2E_NO_NEW_DATA = 5
} abs_rig_e2e_status;

/* Sequence check of one frame stream. One out-of-sequence frame does not move the
 * sequence; the stream resynchronises when the next frame follows it, or at once when
 * `fresh`: the frame's cycle number has already proved it new (abs_rig_cycle_is_newer),
 * so a counter jump can only mean lost frames. */
typedef struct {
    uint8_t max_delta;      /* the frame's E2EMaxDeltaCounter */
    bool synced;            /* false until the first frame, and after a reset */
    uint8_t last;
    bool has_candidate;
    uint8_t candidate;      /* counter of the last out-of-sequence frame */
} abs_rig_e2e_checker;

void abs_rig_e2e_checker_init(abs_rig_e2e_checker *checker, uint8_t max_delta);

abs_rig_e2e_status abs_rig_e2e_check(abs_rig_e2e_checker *checker, uint8_t counter, bool crc_ok,
                                     bool fresh);

/* The firmware's stale-command rule: a BrakeCommand is acted on only if its 12-bit
 * CycleCounter is ahead of the last accepted one by 1..100 (check it, on a frame whose
 * CRC holds, before abs_rig_e2e_check: a stale one must not move the sequence). */
bool abs_rig_cycle_is_newer(uint16_t cycle, uint16_t last_accepted);

#ifdef __cplusplus
}
#endif

#endif
