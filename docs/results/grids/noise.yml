# Context noise (paper appendix, "robustness", on Ant Direction with sigma in 0.01-0.2): AntDir's
# per-step direction x_t = theta + N(0, sigma^2) (what the reward and the context source see) with
# sigma 0.1 (the default), 0.2 (the paper's largest) and 0.4; the context source's conjugate model
# reads sigma from the env. std0.1 is the main grid's default (the same settings): its runs are
# evaluated where the main grid trained them. ppo and oracle_ppo at each level set that level's
# normalised scale (0 and 1): the noise also blurs the reward, so every agent's return falls with it.
name: noise
algos: [secbad_ppo, varibad_ppo, ppo, oracle_ppo]
envs: [SeCBAD-AntDir-v0]
seeds: [0, 1, 2]
results: docs/results/noise/runs
logs: logs/grid/noise
variants:
  std0.1:
    models_from: {grid: main.yml, variant: default}
  std0.2:
    env_kwargs: {noise_std: 0.2}
  std0.4:
    env_kwargs: {noise_std: 0.4}
