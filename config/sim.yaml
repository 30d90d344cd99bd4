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

cam_motor:
  ros__parameters:
    port: /tmp/airdamper_rig/devices/cam_motor

lvdt_base:
  ros__parameters:
    port: /tmp/airdamper_rig/devices/lvdt_base

lvdt_sprung:
  ros__parameters:
    port: /tmp/airdamper_rig/devices/lvdt_sprung

pressure_controller:
  ros__parameters:
    port: /tmp/airdamper_rig/devices/pressure
