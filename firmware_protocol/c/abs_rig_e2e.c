#include "abs_rig_e2e.h"

static uint8_t crc8_update(uint8_t crc, uint8_t byte)
{
    crc ^= byte;
    for (int bit = 0; bit < 8; bit++) {
        unsigned shifted = (unsigned)crc << 1;
        crc = (uint8_t)((crc & 0x80u) ? (shifted ^ 0x1Du) : shifted);
    }
    return crc;
}

uint8_t abs_rig_e2e_crc8(uint16_t data_id, const uint8_t *frame, size_t length)
{
    uint8_t crc = 0xFFu;
    crc = crc8_update(crc, (uint8_t)(data_id & 0xFFu));
    crc = crc8_update(crc, (uint8_t)(data_id >> 8));
    for (size_t i = 1; i < length; i++) {
        crc = crc8_update(crc, frame[i]);
    }
    return (uint8_t)(crc ^ 0xFFu);
}

void abs_rig_e2e_protect(uint16_t data_id, uint8_t *frame, size_t length)
{
    frame[0] = abs_rig_e2e_crc8(data_id, frame, length);
}

bool abs_rig_e2e_crc_ok(uint16_t data_id, const uint8_t *frame, size_t length)
{
    return frame[0] == abs_rig_e2e_crc8(data_id, frame, length);
}

#define COUNTER_MODULO 15u
#define CYCLE_MODULO 4096u
#define COMMAND_MAX_STEP 100u  /* firmware_protocol/contract.py COMMAND_MAX_STEP */

void abs_rig_e2e_checker_init(abs_rig_e2e_checker *checker, uint8_t max_delta)
{
    checker->max_delta = max_delta;
    checker->synced = false;
    checker->last = 0;
    checker->has_candidate = false;
    checker->candidate = 0;
}

static abs_rig_e2e_status classify(const abs_rig_e2e_checker *checker, unsigned delta)
{
    if (delta == 0u) {
        return ABS_RIG_E2E_REPEATED;
    }
    if (delta == 1u) {
        return ABS_RIG_E2E_OK;
    }
    return delta <= checker->max_delta ? ABS_RIG_E2E_OK_SOME_LOST : ABS_RIG_E2E_WRONG_SEQUENCE;
}

static unsigned counter_delta(uint8_t counter, uint8_t from)
{
    return ((unsigned)counter + COUNTER_MODULO - from) % COUNTER_MODULO;
}

abs_rig_e2e_status abs_rig_e2e_check(abs_rig_e2e_checker *checker, uint8_t counter, bool crc_ok,
                                     bool fresh)
{
    if (!crc_ok) {
        return ABS_RIG_E2E_WRONG_CRC;
    }
    if (counter >= COUNTER_MODULO) {
        return ABS_RIG_E2E_WRONG_SEQUENCE;  /* 15 is not a counter value */
    }
    if (!checker->synced) {
        checker->synced = true;
        checker->last = counter;
        return ABS_RIG_E2E_OK;
    }
    abs_rig_e2e_status status = classify(checker, counter_delta(counter, checker->last));
    if (status == ABS_RIG_E2E_WRONG_SEQUENCE) {
        abs_rig_e2e_status from_candidate = checker->has_candidate
            ? classify(checker, counter_delta(counter, checker->candidate)) : ABS_RIG_E2E_WRONG_SEQUENCE;
        if (fresh || from_candidate == ABS_RIG_E2E_OK || from_candidate == ABS_RIG_E2E_OK_SOME_LOST) {
            checker->last = counter;  /* lost frames, or a restarted sender */
            checker->has_candidate = false;
            return ABS_RIG_E2E_OK_SOME_LOST;
        }
        checker->has_candidate = true;
        checker->candidate = counter;
    } else if (status != ABS_RIG_E2E_REPEATED) {
        checker->last = counter;
        checker->has_candidate = false;
    }
    return status;
}

bool abs_rig_cycle_is_newer(uint16_t cycle, uint16_t last_accepted)
{
    unsigned delta = ((unsigned)cycle + CYCLE_MODULO - (last_accepted % CYCLE_MODULO)) % CYCLE_MODULO;
    return delta > 0u && delta <= COMMAND_MAX_STEP;
}
