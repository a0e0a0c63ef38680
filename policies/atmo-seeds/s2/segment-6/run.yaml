seed: 2
randomization: paper defaults
device: cpu
raw_env_steps_per_s: 15548
started_from: runs/r2/segment-5
