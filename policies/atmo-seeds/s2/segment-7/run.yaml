seed: 2
randomization: /work/main/policies/atmo/training_randomization.yaml
device: cpu
raw_env_steps_per_s: 27016
started_from: runs/r2/segment-6
