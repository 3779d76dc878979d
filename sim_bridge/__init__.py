"""The software vehicle: the paper's dynamics, rotor mixing, disturbances, and a PX4-like
MAVLink autopilot face on UDP. The physics steps with no network at all."""
