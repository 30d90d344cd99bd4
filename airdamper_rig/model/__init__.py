"""Pure physics of the rig (no ROS): damper design equations, FRFs, optima and the plant ODE."""
