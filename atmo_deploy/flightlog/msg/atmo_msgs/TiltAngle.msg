# Measured tilt angle of the rotor arms.
uint64 timestamp # [us] Time since system start
uint64 timestamp_sample # [us] Time the angle was sampled
float32 angle # [rad] Arm tilt, 0 = drone configuration, pi/2 = rover
