# Segment-length prior (paper Fig. 6): the exact env hazard, the constant 1/80 ("prior 1"), the
# empirical hazard of the env's segment process ("prior 2"), each in training and in the trajectory
# posterior (trajectory_hazard 'same': the paper's setting), and a mismatch (trained at mean 80,
# evaluated at mean 40), secbad_ppo, 3 seeds. The evaluation-only variants (model_from) evaluate
# the exact-hazard models again with our default trajectory prior (the memoryless one) and under
# the mismatch; they train nothing.
name: prior
algos: [secbad_ppo]
envs: [SeCBAD-CheetahDir-v0]
seeds: [0, 1, 2]
results: docs/results/prior/runs
logs: logs/grid/prior
variants:
  exact:
    eval_load_kwargs: {trajectory_hazard: "'same'"}
  constant_1_80:
    hyperparams: {hazard: 0.0125}
    eval_load_kwargs: {trajectory_hazard: "'same'"}
  empirical:
    hyperparams: {hazard: "'empirical'"}
    eval_load_kwargs: {trajectory_hazard: "'same'"}
  exact_default_prior:
    model_from: exact
  mismatch_eval_mean40:
    model_from: exact
    eval_env_kwargs: {segment_params: "dict(mean=40, std=10, min_length=5)"}
    eval_load_kwargs: {trajectory_hazard: "'same'"}
  mismatch_eval_mean40_default_prior:
    model_from: exact
    eval_env_kwargs: {segment_params: "dict(mean=40, std=10, min_length=5)"}
