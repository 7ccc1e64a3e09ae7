# Segment-length prior (paper Fig. 6): the exact env hazard, the constant 1/80 ("prior 1"), the
# empirical hazard of the env's segment process ("prior 2"), and a mismatch (trained at mean 80,
# evaluated at mean 40), secbad_ppo, 3 seeds.
name: prior
algos: [secbad_ppo]
envs: [SeCBAD-CheetahDir-v0]
seeds: [0, 1, 2]
results: docs/results/prior/runs
logs: logs/grid/prior
variants:
  exact: {}
  constant_1_80:
    hyperparams: {hazard: 0.0125}
  empirical:
    hyperparams: {hazard: "'empirical'"}
  mismatch_eval_mean40:
    eval_env_kwargs: {segment_params: "dict(mean=40, std=10, min_length=5)"}
