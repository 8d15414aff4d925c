/* The C core's edges that no stream reaches: NULL arguments and limits out of order are
 * refused without a write; a NULL buffer of length 8 is a bad frame, never read. Exit 0,
 * or the number of the first check that failed (tests/test_firmware_vectors.py, and
 * make mutation's C score). */
#include <stdint.h>
#include <string.h>

#include "abs_rig_fw.h"

#define CHECK(n, cond) do { if (!(cond)) return (n); } while (0)

static const abs_rig_fw_limits GOOD = {1281, 198, 1600, 2866, 491, 76, 614, 716};

static int refused(abs_rig_fw_limits lim)
{
    static abs_rig_fw fw;
    memset(&fw, 0x5A, sizeof fw);
    int rc = abs_rig_fw_init(&fw, &lim);
    const unsigned char *bytes = (const unsigned char *)&fw;
    for (size_t i = 0; i < sizeof fw; i++) {
        if (bytes[i] != 0x5A) {
            return 0;  /* written although refused */
        }
    }
    return rc == -1;
}

int main(void)
{
    static abs_rig_fw fw;
    abs_rig_fw_limits lim = GOOD;
    CHECK(1, abs_rig_fw_init(NULL, &lim) == -1);
    CHECK(2, refused(GOOD) == 0);                         /* the good limits are taken */
    memset(&fw, 0x5A, sizeof fw);
    CHECK(3, abs_rig_fw_init(&fw, NULL) == -1);
    lim = GOOD; lim.min_speed_counts = 0;
    CHECK(4, refused(lim));
    lim = GOOD; lim.min_speed_counts = -1;
    CHECK(5, refused(lim));
    lim = GOOD; lim.min_speed_counts = lim.spin_up_counts;
    CHECK(6, refused(lim));
    lim = GOOD; lim.min_speed_counts = lim.spin_up_counts + 1;
    CHECK(15, refused(lim));
    lim = GOOD; lim.overspeed_counts = lim.spin_up_counts - 1;
    CHECK(7, refused(lim));
    lim = GOOD; lim.brake_clamp_pwm = 4096;
    CHECK(8, refused(lim));
    lim = GOOD; lim.overspeed_counts = lim.spin_up_counts; lim.brake_clamp_pwm = 4095; lim.min_speed_counts = 1;
    CHECK(9, abs_rig_fw_init(&fw, &lim) == 0);             /* every bound itself is allowed */

    CHECK(10, abs_rig_fw_init(&fw, &GOOD) == 0);
    abs_rig_fw copy;
    memcpy(&copy, &fw, sizeof fw);
    abs_rig_fw_output out;
    uint8_t frame[8] = {0};
    abs_rig_fw_on_frame(NULL, 0x100u, frame, 8, 1000u, 0, 0, &out);   /* no state: nothing to do, no crash */
    abs_rig_fw_tick(NULL, 1000u, 0, 0, &out);
    abs_rig_fw_note_reply_delay(NULL, 5u);
    memset(&out, 0xA5, sizeof out);
    abs_rig_fw_on_frame(&fw, 0x100u, frame, 8, 1000u, 0, 0, NULL);    /* nowhere to answer: nothing done */
    abs_rig_fw_tick(&fw, 1000u, 0, 0, NULL);
    CHECK(11, memcmp(&copy, &fw, sizeof fw) == 0);
    CHECK(12, abs_rig_fw_snapshot(NULL, NULL, 0) == 0);

    memset(&out, 0xA5, sizeof out);
    abs_rig_fw_on_frame(&fw, 0x100u, NULL, 8, 1000u, 0, 0, &out);      /* a NULL buffer said to hold 8 bytes */
    CHECK(13, out.n_frames == 0 && out.brake_pwm == 0 && out.drive_pwm == 0 && out.state == 0);
    CHECK(14, fw.bad_frames == 1 && fw.rx_wrong_length == 1 && fw.bad_since_status);
    return 0;
}
