/* Test driver: the C receiver checks on a stream of frames, as the rig firmware runs them.
 * argv[1]: E2EMaxDeltaCounter. stdin: one frame per line, "<counter> <crc_ok 0|1> <cycle>"
 * (cycle -1: a frame without a cycle number); stdout: one status per line, "STALE" for a
 * frame the cycle rule refused (it leaves the sequence alone). */
#include <stdio.h>
#include <stdlib.h>

#include "abs_rig_e2e.h"

int main(int argc, char **argv)
{
    static const char *const names[] = {"OK", "REPEATED", "OK_SOME_LOST", "WRONG_SEQUENCE", "WRONG_CRC",
                                        "NO_NEW_DATA"};
    abs_rig_e2e_checker checker;
    unsigned counter, crc_ok;
    int cycle;
    bool have_last = false;
    uint16_t last_cycle = 0;

    if (argc != 2) {
        return 2;
    }
    abs_rig_e2e_checker_init(&checker, (uint8_t)atoi(argv[1]));
    while (scanf("%u %u %d", &counter, &crc_ok, &cycle) == 3) {
        if (crc_ok && cycle >= 0 && have_last && !abs_rig_cycle_is_newer((uint16_t)cycle, last_cycle)) {
            printf("STALE\n");
            continue;
        }
        /* A frame with a cycle number that passed the stale rule is new. */
        abs_rig_e2e_status status = abs_rig_e2e_check(&checker, (uint8_t)counter, crc_ok != 0u,
                                                      crc_ok != 0u && cycle >= 0);
        if (cycle >= 0 && (status == ABS_RIG_E2E_OK || status == ABS_RIG_E2E_OK_SOME_LOST)) {
            have_last = true;
            last_cycle = (uint16_t)cycle;
        }
        printf("%s\n", names[status]);
    }
    return 0;
}
