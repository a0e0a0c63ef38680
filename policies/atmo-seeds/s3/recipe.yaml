# The recipe of this policy: seven segments of one seed, each started from the checkpoint of the
# one before (README.md, "Training: the recipe"). Train it for another seed with
#   atmo-train recipe policies/atmo/recipe.yaml --seed 1 -o runs/recipe-s1
# Each segment names what changes; stages accumulate; randomization is per segment (none: the
# paper's ranges); run.max_env_steps counts over the whole recipe.
schema: atmo-recipe/1
description: >-
  Seed 0 of the persistent-torque disturbance (paper+bias) on the braking default, trained on
  with more tilt reward, wider T_m and delay ranges, a faster descent far from the ground and a
  smaller KL target (sessions 17-19 of issue 14).
base:
  env: {disturbance: paper+bias}
  run: {eval_interval_steps: 1998848, max_wall_time_s: 200000}
segments:
  - config: {run: {max_env_steps: 22020096}}
  - config:
      stages: [{at_update: 1344, reward: {tilt: 0.8}}]
      run: {max_env_steps: 32014336}
  - config:
      stages: [{at_update: 1954, reward: {tilt: 1.2}}]
      run: {max_env_steps: 40009728}
  - randomization: training_randomization.yaml
    config: {run: {max_env_steps: 48005120}}
  - config:
      stages: [{at_update: 2926, reward: {descent_speed: 0.7}}]
      run: {max_env_steps: 54001664}
  - config:
      stages: [{at_update: 3291, reward: {tilt: 1.6}}]
      ppo: {desired_kl: 0.005}
      run: {eval_interval_steps: 999424, eval_episodes: 384, max_env_steps: 62000000}
  - randomization: training_randomization.yaml
    config: {run: {max_env_steps: 68000000}}
