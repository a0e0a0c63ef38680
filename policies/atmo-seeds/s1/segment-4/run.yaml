seed: 1
randomization: /work/main/policies/atmo/training_randomization.yaml
device: cpu
raw_env_steps_per_s: 13371
started_from: runs/r1/segment-3
