# The zoo's env count (the throughput issue, part 2): does learning at 16 envs match learning at 8,
# for every algorithm alike, at the same 1M budget? The zoo entries use 8 envs; the paper's and
# VariBAD's MuJoCo runs use 16 processes, and the fixed per-vector-step cost of the belief family
# weighs half as much per env step at 16. Variant n16 changes n_envs alone, for every algorithm
# (equal settings): n_steps stays 256, so a rollout holds 4,096 steps and the budget has half as
# many PPO rollouts (the same number of minibatch steps) and half as many VAE rounds, each on twice
# the data. Both variants are trained here at one commit (the main grid's 8-env runs are older
# entries). A choice of a default, so it is read on the validation episodes (seeds 100-119).
# python -m sb3_secbad.experiments run docs/results/grids/envcount.yml --num-cpus 2
# python -m sb3_secbad.experiments aggregate docs/results/envcount/runs --out docs/results/envcount --trend n8 n16
name: envcount
algos: [ppo, oracle_ppo, varibad_ppo, secbad_ppo]
envs: [SeCBAD-CheetahDir-v0, SeCBAD-AntDir-v0]
seeds: [0, 1, 2]
episodes: validation
results: docs/results/envcount/runs
logs: logs/grid/envcount
variants:
  n8: {}
  n16:
    hyperparams: {n_envs: 16}
