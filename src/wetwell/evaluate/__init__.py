"""Every controller on the same days, on the emulator and the physics, against the optimum (issue 7)."""
