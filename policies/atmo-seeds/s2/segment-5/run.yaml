seed: 2
randomization: paper defaults
device: cpu
raw_env_steps_per_s: 17550
started_from: runs/r2/segment-4
