# The rig of issue 29's symptom (docs/identification.md, "Finding the rig"): load after rig.yaml and sim.yaml.
# Spring +56 % and zeta1 0.10 as config/sim_stiff_rig.yaml, with a still narrower capillary (1.6 mm): the
# dashpot nearly locks the cylinder spring, so at the 2 bar start the resonance is at 7.4 Hz, above the
# cam's 6 Hz, and the default sweep (up to 4.96 Hz) rises to its top. From about 2.8 bar on it falls inside
# the cam's range; the H-infinity best pressure is 3.9 bar (peak 1.105 at 3.39 Hz).
sim_plant:
  ros__parameters:
    plant:
      spring_rate_n_per_m: 1515.6
      system_damping_ratio: 0.10
      pipe_diameter_m: 0.0016
