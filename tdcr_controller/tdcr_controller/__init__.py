"""Zero-net-extension constraint, reference trajectories, Jacobian baseline and neural controller nodes for the TDCR."""
