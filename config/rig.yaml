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

cam_motor:            # docs/hardware_nodes.md
  ros__parameters:
    port: /dev/ttyUSB0
    excitation_hz: 0.0        # dynamic; 0 stops
    max_excitation_hz: 6.0
    ramp_hz_per_s: 5.0        # dynamic; fast: a sweep step is over in well under a cycle (docs/estimator.md)
    sample_rate_hz: 100.0     # encoder feedback

lvdt_base:
  ros__parameters:
    port: /dev/ttyUSB1
    joint_name: base
    meters_per_count: 1.220703125e-05   # 12-bit ADC over +/-25 mm
    offset_m: 0.0
    sample_rate_hz: 250.0

lvdt_sprung:
  ros__parameters:
    port: /dev/ttyUSB2
    joint_name: sprung_mass
    meters_per_count: 1.220703125e-05
    offset_m: 0.0
    sample_rate_hz: 250.0

pressure_controller:
  ros__parameters:
    port: /dev/ttyUSB3
    target_zeta_a: 0.33       # dynamic; -> 2 bar abs with the default geometry
    pressure_min_pa: 101325.0
    pressure_max_pa: 600000.0
    kp: 3.5e-06               # holding PID: valve command per Pa at the fill gain of 2 bar (dynamic, bumpless)
    ki: 4.4e-07               # per Pa s
    kd: 0.0                   # s per Pa, on the filtered pressure
    filter_cutoff_hz: 0.3     # 2nd-order low-pass before the holding PID (tank ripple at the excitation)
    landing_time_s: 0.02      # a transfer lands on the setpoint with this time constant (>= 2x loop delay)
    thermal_time_constant_s: 40.0   # prior of the tanks' heat exchange, until identified from the data
    pressure_timeout_s: 0.5   # no pressure frame this long (steady clock) -> valve closed, hold
    sample_rate_hz: 100.0

transmissibility_estimator:   # docs/estimator.md
  ros__parameters:
    target_rel_std: 0.002       # a point is done when mt1_std / mt1 reaches this
    max_dwell_s: 60.0           # ... or when its measuring window is this long [s]
    min_cycles: 2.0             # shortest measuring window [cycles] (about 2.6 with the inflation limit)
    max_variance_inflation: 1.1 # a point needs var(Mt1) <= this x the noise bound of its window
    harmonics: 5                # harmonics 2..5 fitted as nuisance columns
    settle_bias_rel: 5.0e-05    # leftover-transient bias allowed at the window start (poles of the model)
    transient_fit: true         # model the cam approach (and, when faster, the ringing modes) in the fit
    steady_cycles: 8.0          # steady-state test window without a model [cycles]
    steady_tolerance: 0.0002    # per-cycle relative change regarded as steady
    max_settle_s: 60.0          # measure anyway (steady = 0) after settling this long [s]
    frequency_step_rel: 0.01    # cam frequency change that starts a new dwell
