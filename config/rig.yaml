# Rig parameters for every node. Geometry under /** is shared (read-only hardware constants, SI units).
# Defaults: the paper's rig (Table 1) with the reachable capillary d_pipe = 2.85 mm, l_pipe = 3 m, Nt = 60
# (k = 0.4, zeta_a = 0.33 at pi = 2 bar abs; PHYSICS.md). Lab serial ports below; sim.yaml overrides them.
/**:
  ros__parameters:
    sprung_mass_kg: 4.0
    spring_rate_n_per_m: 970.0
    system_damping_ratio: 0.133
    cylinder_bore_m: 0.030
    piston_diameter_m: 0.02985
    rod_diameter_m: 0.010
    cylinder_height_m: 0.015
    pipe_diameter_m: 0.00285
    pipe_length_m: 3.0
    tank_volume_ratio: 60.0
    polytropic_index: 1.4
    air_viscosity_pa_s: 1.81e-5

cam_motor:
  ros__parameters:
    port: /dev/ttyUSB0
    excitation_hz: 0.0
    max_excitation_hz: 6.0

lvdt_base:
  ros__parameters:
    port: /dev/ttyUSB1
    joint_name: base

lvdt_sprung:
  ros__parameters:
    port: /dev/ttyUSB2
    joint_name: sprung_mass

pressure_controller:
  ros__parameters:
    port: /dev/ttyUSB3
    target_zeta_a: 0.33
    pressure_min_pa: 101325.0
    pressure_max_pa: 600000.0

transmissibility_estimator:
  ros__parameters: {}
