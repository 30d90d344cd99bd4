/* LVDT board harness: ADC0 (A0) follows the control channel's signal (SIG 0 ..., or PTS tables in lockstep
 * with the sim plant); 2.5 V (counts 0) until told otherwise. */
#include "harness.h"

static void init(harness_t *h) {
    static int initialised;
    if (initialised++) return; /* a board reset keeps the signal */
    h->signals[0].kind = SIGNAL_DC;
    h->signals[0].offset_v = 2.5;
}

static const board_model_t model = {.name = "lvdt", .init = init};

int main(int argc, char **argv) { return harness_main(argc, argv, &model); }
