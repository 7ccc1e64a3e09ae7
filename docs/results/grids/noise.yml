# Context noise (paper Fig. 7): CheetahVel's per-step target velocity x_t (what the reward and the
# context source see) drawn with noise of std 0.1 (default), 0.5 and 1.0; the context source's
# conjugate model reads the std from the env. std0.1 is the main grid's default (the same
# settings): its runs are evaluated where the main grid trained them.
name: noise
algos: [secbad_ppo, varibad_ppo]
envs: [SeCBAD-CheetahVel-v0]
seeds: [0, 1, 2]
results: docs/results/noise/runs
logs: logs/grid/noise
variants:
  std0.1:
    models_from: {grid: main.yml, variant: default}
  std0.5:
    env_kwargs: {noise_std: 0.5}
  std1.0:
    env_kwargs: {noise_std: 1.0}
