seed: 3
randomization: paper defaults
device: cpu
raw_env_steps_per_s: 12776
