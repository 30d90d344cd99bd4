# The whole rig on its real firmware: every board (cam motor, both LVDTs, pressure/valve) runs its AVR image
# under simavr in lockstep with the simulated plant, instead of the Python emulators (docs/firmware.md, "The
# sim plant on firmware boards"). Loaded after rig.yaml and sim.yaml by `airdamper up --sim --firmware`,
# `airdamper sweep --sim --firmware` and `airdamper tune --sim --firmware`; `make firmware` builds the images
# (the first start builds them too).
sim_plant:
  ros__parameters:
    firmware_boards: all
