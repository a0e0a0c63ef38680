seed: 1
randomization: /work/main/policies/atmo/training_randomization.yaml
device: cpu
raw_env_steps_per_s: 18414
started_from: runs/r1/segment-6
