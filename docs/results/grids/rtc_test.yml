# RTC's return against its references on the test episodes (detection issue, part 3): secbad_ppo as
# its zoo entry trains it today (the change head trained with the model) beside varibad_ppo, ppo
# and oracle_ppo with their zoo entries (the same PPO settings and budget), 5 seeds each so that an
# exact one-sided test can decide a per-env claim after Holm's correction (3 against 3 cannot:
# complete separation is p = 0.05), evaluated on the test episodes (seeds 10000-10049), never used
# for a choice. GCC has no training: `evaluate.py --model gcc --episodes test` on the same episodes.
# python -m sb3_secbad.experiments run docs/results/grids/rtc_test.yml --num-cpus 2
#
# Variants: default is the zoo entries as they were at 5a92d4a (the change head, unit decoder noise,
# one VAE update per rollout). student_t retrains the belief family (secbad_ppo and varibad_ppo,
# the same belief settings) with the Student-t decoder noise and 8 VAE updates per rollout, chosen
# on validation episodes on 3 seeds (docs/results/detection), with G*_t held online at 0.5 nats
# (hold_margin: secbad_ppo's MAP reading; varibad_ppo's policy reads its one-segment belief, which
# the hold does not change). ppo and oracle_ppo do not read a belief: their default runs are the
# references (aggregate --variant student_t --others-from default).
name: rtc_test
algos: [secbad_ppo, varibad_ppo, ppo, oracle_ppo]
envs: [SeCBAD-RTC-v0]
seeds: [0, 1, 2, 3, 4]
episodes: test
results: docs/results/rtc_test/runs
logs: logs/grid/rtc_test
variants:
  default: {}
  student_t:
    algos: [secbad_ppo, varibad_ppo]
    hyperparams: {decoder_noise: "'student_t'", vae_updates: 8, hold_margin: 0.5}
