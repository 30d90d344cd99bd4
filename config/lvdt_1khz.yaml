# Both LVDT boards at 1 kHz instead of rig.yaml's 250 Hz: load after rig.yaml (and sim.yaml), e.g.
# `airdamper sweep --sim --params config/lvdt_1khz.yaml`. The conditioner's noise comes through its 250 Hz
# bandwidth, so neighbouring samples share 21 % of it: each point's mt1_std falls by about 1.65x at the same
# window (not 2x), and `--max-error 1e-3` needs about 52 s of plant time instead of 83 s (docs/estimator.md,
# "LVDT rate"). No measurable CPU cost during a sweep; four times the LVDT bytes in a bag.
# The 1 Mbaud link carries 2500 LVD lines/s; 1 kHz samples the conditioner's 200-300 Hz bandwidth properly.
lvdt_base:
  ros__parameters:
    sample_rate_hz: 1000.0
lvdt_sprung:
  ros__parameters:
    sample_rate_hz: 1000.0
sim_plant:
  ros__parameters:
    lvdt_sample_rate_hz: 1000.0  # the emulated boards boot at the nodes' rate
