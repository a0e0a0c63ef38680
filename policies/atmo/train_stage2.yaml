# Stage 2 (resumed from stage 1's checkpoint): the defaults, i.e. with distance_linear -0.5,
# up to update 1050.
env: {num_envs: 512}
ppo: {horizon: 32}
run: {max_wall_time_s: 4200, max_env_steps: 17203200, eval_interval_s: 90, eval_episodes: 256}
