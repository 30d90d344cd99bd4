# Simulated rig: every node on sim time from /clock, boards emulated by sim_plant on pseudo-terminals
# whose stable symlinks live in device_dir. Loaded after rig.yaml (later files win).
/**:
  ros__parameters:
    use_sim_time: true

sim_plant:
  ros__parameters:
    use_sim_time: false   # the plant is the clock source
    publish_clock: true
    device_dir: /tmp/airdamper_rig/devices
    model: physical       # physical (pressure states, three-element) | paper (Maxwell element)
    seed: 0
    real_time_factor: 1.0
    initial_pressure_pa: 200000.0   # 2 bar abs: zeta_a 0.33, k 0.4 with the default geometry
    # every other parameter (valves, sensors, faults): docs/sim_plant.md

cam_motor:
  ros__parameters:
    port: /tmp/airdamper_rig/devices/cam_motor
    clock_quantile: 0.25   # only with tick_clock: false (receipts on the node clock, in /clock steps)

lvdt_base:
  ros__parameters:
    port: /tmp/airdamper_rig/devices/lvdt_base
    clock_quantile: 0.25   # only with tick_clock: false (receipts on the node clock, in /clock steps)

lvdt_sprung:
  ros__parameters:
    port: /tmp/airdamper_rig/devices/lvdt_sprung
    clock_quantile: 0.25   # only with tick_clock: false (receipts on the node clock, in /clock steps)

pressure_controller:
  ros__parameters:
    port: /tmp/airdamper_rig/devices/pressure
    clock_quantile: 0.25   # only with tick_clock: false (receipts on the node clock, in /clock steps)
