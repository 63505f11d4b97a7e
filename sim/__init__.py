"""The simulated world, its emulated hardware, and the scenarios."""
