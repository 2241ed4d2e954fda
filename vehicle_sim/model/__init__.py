"""The simulated vehicle itself, pure (numpy/scipy at most, time injected): point-mass dynamics,
autopilot, faults, parameters and the vehicle facade. The coming 6-DOF model lives here too."""
