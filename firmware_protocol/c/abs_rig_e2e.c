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
