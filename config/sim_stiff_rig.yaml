# A simulated rig that is not the nominal one (make demo-identify, docs/identification.md): load after
# rig.yaml and sim.yaml. Only sim_plant's physics uses plant.*; every other node keeps the nominal /** values.
# Spring +56 % (f1 25 % above nominal, the paper's experimental shift), less structural damping, and a thinner
# capillary: its best pressure (H-infinity) is 2.26 bar, inside the window, where the nominal geometry would
# pick 1 atm (5.2 % higher peak).
sim_plant:
  ros__parameters:
    plant:
      spring_rate_n_per_m: 1515.6
      system_damping_ratio: 0.10
      pipe_diameter_m: 0.0018
