# Stage 1 of the shipped run: defaults without the linear distance term, 750 PPO updates.
env: {num_envs: 512}
ppo: {horizon: 32}
reward: {distance_linear: 0.0}
run: {max_wall_time_s: 4200, max_env_steps: 12288000, eval_interval_s: 90, eval_episodes: 256}
