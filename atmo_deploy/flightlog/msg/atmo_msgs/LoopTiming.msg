# Timing of one control loop tick.
uint64 timestamp # [us] Time since system start
float32 state_age_ms # [ms] Age of the state estimate when the action was computed
float32 inference_us # [us] Policy inference time
float32 tick_ms # [ms] Time since the previous tick
