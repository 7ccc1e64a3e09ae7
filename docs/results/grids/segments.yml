# Segments per episode: trained and evaluated with segment means 200 (one segment per 200-step
# episode), 80 (the default), 40 and 20, 3 seeds (the paper's appendix ablation varies the episode
# length at a fixed segment length instead); ppo and oracle_ppo fix each
# variant's normalised score. mean80 is the main grid's default (the same settings): its runs are
# evaluated where the main grid trained them, nothing is trained twice.
name: segments
algos: [secbad_ppo, varibad_ppo, ppo, oracle_ppo]
envs: [SeCBAD-CheetahDir-v0]
seeds: [0, 1, 2]
results: docs/results/segments/runs
logs: logs/grid/segments
variants:
  mean200:
    env_kwargs: {segment_distribution: "'fixed'", segment_params: "dict(length=200)"}
  mean80:
    models_from: {grid: main.yml, variant: default}
  mean40:
    env_kwargs: {segment_params: "dict(mean=40, std=10, min_length=5)"}
  mean20:
    env_kwargs: {segment_params: "dict(mean=20, std=5, min_length=3)"}
