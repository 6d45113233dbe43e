"""The SITL autopilot shim: one simulated vehicle behind MAVLink 2 (JSBSim fixed-wing, kinematic
quadrotor, sensors, the inner attitude loop) and the runners that drive shims in time."""
