# Tilt rate command sent to the arm servos.
uint64 timestamp # [us] Time since system start
float32 rate # [-] Fraction of the tilt rate limit, in [-1, 1]
