# RTC's return against its references on the test episodes (detection issue, part 3): secbad_ppo as
# its zoo entry trains it today (the change head trained with the model) beside varibad_ppo, ppo
# and oracle_ppo with their zoo entries (the same PPO settings and budget), 5 seeds each so that an
# exact one-sided test can decide a per-env claim after Holm's correction (3 against 3 cannot:
# complete separation is p = 0.05), evaluated on the test episodes (seeds 10000-10049), never used
# for a choice. GCC has no training: `evaluate.py --model gcc --episodes test` on the same episodes.
# python -m sb3_secbad.experiments run docs/results/grids/rtc_test.yml --num-cpus 2
name: rtc_test
algos: [secbad_ppo, varibad_ppo, ppo, oracle_ppo]
envs: [SeCBAD-RTC-v0]
seeds: [0, 1, 2, 3, 4]
episodes: test
results: docs/results/rtc_test/runs
logs: logs/grid/rtc_test
