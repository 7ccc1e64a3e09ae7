# Detection issue, confirmation: the unit decoder noise (the paper's) against the learned one,
# secbad_ppo on four tasks at the 1M zoo budget, 3 seeds; each trained model is evaluated with three
# priors of the trajectory posterior that predict acts on (trajectory_hazard): the training hazard
# itself ("same": the env's exact clipped-normal hazard, the paper's setting), the memoryless
# hazard with the same mean length ("constant") and the hazard of effective segments
# ("effective"). The evaluation-only variants train nothing (model_from).
# python -m sb3_secbad.experiments run docs/results/grids/detection_noise.yml --num-cpus 2
name: detection_noise
algos: [secbad_ppo]
envs: [SeCBAD-CheetahDir-v0, SeCBAD-RTC-v0, SeCBAD-CheetahVel-v0, SeCBAD-AntDir-v0]
seeds: [0, 1, 2]
eval_episodes: 20
eval_seed: 100
results: docs/results/detection/runs
logs: logs/grid/detection_noise
variants:
  unit:
    hyperparams: {decoder_noise: "'unit'"}
    eval_load_kwargs: {trajectory_hazard: "'same'"}
  learned:
    hyperparams: {decoder_noise: "'learned'"}
    eval_load_kwargs: {trajectory_hazard: "'same'"}
  unit_constant:
    model_from: unit
    eval_load_kwargs: {trajectory_hazard: "'constant'"}
  learned_constant:
    model_from: learned
    eval_load_kwargs: {trajectory_hazard: "'constant'"}
  unit_effective:
    model_from: unit
    eval_load_kwargs: {trajectory_hazard: "'effective'"}
  learned_effective:
    model_from: learned
    eval_load_kwargs: {trajectory_hazard: "'effective'"}
