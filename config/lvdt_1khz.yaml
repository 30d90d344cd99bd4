# Both LVDT boards at 1 kHz instead of rig.yaml's 250 Hz: load after rig.yaml (and sim.yaml), e.g.
# `airdamper sweep --sim --params config/lvdt_1khz.yaml`. Four times the samples per window halve each
# point's mt1_std, so the default 17-point sweep keeps every point within 0.1 % of theory in the same
# plant time (docs/estimator.md, "LVDT rate"). Cost: about 12 % of a core more during a sweep.
# The 1 Mbaud link carries 2500 LVD lines/s; the conditioner's 200-300 Hz bandwidth is still sampled well.
lvdt_base:
  ros__parameters:
    sample_rate_hz: 1000.0
lvdt_sprung:
  ros__parameters:
    sample_rate_hz: 1000.0
sim_plant:
  ros__parameters:
    lvdt_sample_rate_hz: 1000.0  # the emulated boards boot at the nodes' rate
