seed: 1
randomization: paper defaults
device: cpu
raw_env_steps_per_s: 17801
started_from: runs/r1/segment-4
