# Detection issue, confirmation: the unit decoder noise (the paper's, today's default) against the
# learned one, and the learned one with the constant 1/80 hazard (the best detection of the
# CheetahDir screen), secbad_ppo on four tasks at the 1M zoo budget, 3 seeds; else the zoo's.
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
  learned:
    hyperparams: {decoder_noise: "'learned'"}
  learned_constant_hazard:
    hyperparams: {decoder_noise: "'learned'", hazard: 0.0125}
