# Seeds 3 and 4 of the two belief models of the main comparison (the issue asks for 5 where time
# allows): the same runs as grids/main.yml, into the same results and logs folders, so
# `aggregate docs/results/main/runs` counts them with seeds 0-2. Run it once main.yml is done.
# python -m sb3_secbad.experiments run docs/results/grids/main_seeds34.yml --num-cpus 2
name: main
algos: [secbad_ppo, varibad_ppo]
envs: [SeCBAD-CheetahDir-v0, SeCBAD-CheetahVel-v0, SeCBAD-AntDir-v0, SeCBAD-RTC-v0]
seeds: [3, 4]
results: docs/results/main/runs
logs: logs/grid/main
