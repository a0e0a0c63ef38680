seed: 4
randomization: paper defaults
device: cpu
raw_env_steps_per_s: 11537
