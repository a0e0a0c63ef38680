seed: 2
randomization: paper defaults
device: cpu
raw_env_steps_per_s: 18903
started_from: runs/r2/segment-2
