"""JSBSim-backed autopilot shim speaking MAVLink, and the simulated world."""
