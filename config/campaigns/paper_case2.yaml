# The rig of the paper's case (ii) (Figure 15, Table 5): k = 0.2 and zeta_a = 0.2 together. On the default rig
# zeta_a sqrt(k) = Q2 = 0.208 is fixed by the capillary, so k = 0.2 would need zeta_a = 0.47, and at Nt = 60
# k = 0.2 needs 1.0 bar abs, below the atmosphere the valve vents to. So: a tank twice as large (Nt = 120:
# k = 0.2 at 2.0 bar) and the same 2.85 mm capillary cut to 1.291 m (Q2 = 0.2 sqrt(0.2) = 0.0894);
# `airdamper theory design --k 0.2 --zeta-a 0.2 --pressure-pa 2e5` gives these. target_zeta_a 0.2 is then
# 2.006 bar abs with k = 0.1999. Used after config/rig.yaml (and sim.yaml); the sim plant follows (plant.*).
/**:
  ros__parameters:
    tank_volume_ratio: 120.0
    pipe_length_m: 1.291
pressure_controller:
  ros__parameters:
    target_zeta_a: 0.2   # the start-up target must be reachable on this rig (0.33 would need 0.74 bar)
