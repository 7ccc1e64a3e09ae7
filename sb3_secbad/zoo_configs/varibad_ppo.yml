# VariBAD on the same machinery: one segment per episode (SeCBAD's code with that segmentation).
# Ant tasks: observations normalised and the action std starting at e^-1, as for secbad_ppo.

# SeCBAD-AntDir-v0: budget 1e+06 steps, 32 min measured on 2 cores shared with a second run and the tests; MuJoCo PPO settings shared with every algorithm (see secbad_ppo.yml).
SeCBAD-AntDir-v0:
  normalize: "dict(norm_obs=False, norm_reward=True)"
  normalize_states: true
  n_timesteps: !!float 1e6
  policy: SeCBADPolicy
  policy_kwargs: "dict(log_std_init=-1)"
  env_wrapper: envs.PreviousRewardObservation
  callback:
    - sb3_secbad.ppo.callbacks.TrajectoryDetectionCallback:
        eval_freq: 50000
  latent_dim: 10
  # the belief model's settings are secbad_ppo's (equal settings): Student-t decoder noise
  decoder_noise: student_t
  vae_updates: 8
  n_envs: 8
  learning_rate: !!float 3e-4
  n_steps: 256
  batch_size: 512
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5

# SeCBAD-AntVel-v0: budget 1e+06 steps, about 14 min on a 2-core CPU; the paper trains far longer (its curves run to 1e8 frames).
SeCBAD-AntVel-v0:
  normalize_states: true
  n_timesteps: !!float 1e6
  policy: SeCBADPolicy
  policy_kwargs: "dict(log_std_init=-1)"
  env_wrapper: envs.PreviousRewardObservation
  callback:
    - sb3_secbad.ppo.callbacks.TrajectoryDetectionCallback:
        eval_freq: 50000
  latent_dim: 10
  n_envs: 8
  learning_rate: !!float 7e-4
  n_steps: 256
  batch_size: 512
  n_epochs: 4
  gamma: 0.97
  gae_lambda: 0.9
  clip_range: 0.1
  ent_coef: 0.01
  vf_coef: 0.5
  max_grad_norm: 0.5

# SeCBAD-CheetahDir-v0: budget 1e+06 steps, about 7 min on a 2-core CPU; the paper's curves run to 1e8 frames.
SeCBAD-CheetahDir-v0:
  n_timesteps: !!float 1e6
  policy: SeCBADPolicy
  env_wrapper: envs.PreviousRewardObservation
  callback:
    - sb3_secbad.ppo.callbacks.TrajectoryDetectionCallback:
        eval_freq: 50000
  latent_dim: 5
  n_envs: 8
  learning_rate: !!float 7e-4
  n_steps: 256
  batch_size: 512
  n_epochs: 4
  gamma: 0.97
  gae_lambda: 0.9
  clip_range: 0.1
  ent_coef: 0.01
  vf_coef: 0.5
  max_grad_norm: 0.5

# SeCBAD-CheetahVel-v0: budget 1e+06 steps, about 7 min on a 2-core CPU at vae_updates 1 (32 now, the belief family's CheetahVel setting: longer, not yet measured); the paper's curves run to 1e8 frames.
SeCBAD-CheetahVel-v0:
  n_timesteps: !!float 1e6
  policy: SeCBADPolicy
  env_wrapper: envs.PreviousRewardObservation
  callback:
    - sb3_secbad.ppo.callbacks.TrajectoryDetectionCallback:
        eval_freq: 50000
  latent_dim: 5
  vae_updates: 32
  n_envs: 8
  learning_rate: !!float 7e-4
  n_steps: 256
  batch_size: 512
  n_epochs: 4
  gamma: 0.97
  gae_lambda: 0.9
  clip_range: 0.1
  ent_coef: 0.01
  vf_coef: 0.5
  max_grad_norm: 0.5

# SeCBAD-CheetahGoal-v0: budget 1e+06 steps, about 7 min on a 2-core CPU; the paper's curves run to 1e8 frames.
SeCBAD-CheetahGoal-v0:
  n_timesteps: !!float 1e6
  policy: SeCBADPolicy
  env_wrapper: envs.PreviousRewardObservation
  callback:
    - sb3_secbad.ppo.callbacks.TrajectoryDetectionCallback:
        eval_freq: 50000
  latent_dim: 5
  n_envs: 8
  learning_rate: !!float 7e-4
  n_steps: 256
  batch_size: 512
  n_epochs: 4
  gamma: 0.97
  gae_lambda: 0.9
  clip_range: 0.1
  ent_coef: 0.01
  vf_coef: 0.5
  max_grad_norm: 0.5

# SeCBAD-GridWorld-v0: budget 5e+05 steps, about 4 min on a 2-core CPU; the paper's grid world uses exact beliefs, not a learned VAE.
SeCBAD-GridWorld-v0:
  n_timesteps: !!float 5e5
  policy: SeCBADPolicy
  env_wrapper: envs.PreviousRewardObservation
  callback:
    - sb3_secbad.ppo.callbacks.TrajectoryDetectionCallback:
        eval_freq: 50000
  latent_dim: 5
  n_envs: 8
  learning_rate: !!float 7e-4
  n_steps: 256
  batch_size: 512
  n_epochs: 4
  gamma: 0.97
  gae_lambda: 0.9
  clip_range: 0.1
  ent_coef: 0.01
  vf_coef: 0.5
  max_grad_norm: 0.5

# SeCBAD-PointMaze-v0: budget 5e+05 steps, about 3 min on a 2-core CPU (estimated from measured steps/s); goal cells of the U-maze move between segments.
SeCBAD-PointMaze-v0:
  n_timesteps: !!float 5e5
  policy: SeCBADPolicy
  env_wrapper: envs.PreviousRewardObservation
  callback:
    - sb3_secbad.ppo.callbacks.TrajectoryDetectionCallback:
        eval_freq: 50000
  latent_dim: 5
  n_envs: 8
  learning_rate: !!float 7e-4
  n_steps: 256
  batch_size: 512
  n_epochs: 4
  gamma: 0.97
  gae_lambda: 0.9
  clip_range: 0.1
  ent_coef: 0.01
  vf_coef: 0.5
  max_grad_norm: 0.5

# SeCBAD-AntMaze-v0: budget 1e+06 steps, about 14 min on a 2-core CPU (estimated from measured steps/s); goal cells of the U-maze move between segments.
SeCBAD-AntMaze-v0:
  normalize_states: true
  n_timesteps: !!float 1e6
  policy: SeCBADPolicy
  env_wrapper: envs.PreviousRewardObservation
  callback:
    - sb3_secbad.ppo.callbacks.TrajectoryDetectionCallback:
        eval_freq: 50000
  policy_kwargs: "dict(log_std_init=-1)"
  latent_dim: 10
  n_envs: 8
  learning_rate: !!float 7e-4
  n_steps: 256
  batch_size: 512
  n_epochs: 4
  gamma: 0.97
  gae_lambda: 0.9
  clip_range: 0.1
  ent_coef: 0.01
  vf_coef: 0.5
  max_grad_norm: 0.5

# SeCBAD-RTC-v0: budget 1e+06 steps (56 h of simulated calls), about 18 min on a 2-core CPU with 8 VAE updates (two runs in parallel, one thread each; 8 min with one); the paper trains in AlphaRTC, whose budget it does not state.
SeCBAD-RTC-v0:
  n_timesteps: !!float 1e6
  policy: SeCBADPolicy
  env_wrapper: envs.PreviousRewardObservation
  callback:
    - sb3_secbad.ppo.callbacks.TrajectoryDetectionCallback:
        eval_freq: 50000
  latent_dim: 5
  # the belief family's RTC settings (secbad_ppo's entry says why)
  decoder_noise: student_t
  vae_updates: 8
  n_envs: 8
  learning_rate: !!float 7e-4
  n_steps: 256
  batch_size: 512
  n_epochs: 4
  gamma: 0.97
  gae_lambda: 0.9
  clip_range: 0.1
  ent_coef: 0.01
  vf_coef: 0.5
  max_grad_norm: 0.5

# SeCBAD-PendulumMass-v0: budget 3e+05 steps, CPU time not yet measured; the example env of docs/custom_envs.md, made with envs.PiecewiseContextWrapper: Pendulum's mass jumps between segments and only the dynamics reveal it (so the belief family decodes states).
SeCBAD-PendulumMass-v0:
  n_timesteps: !!float 3e5
  normalize_states: true
  policy: SeCBADPolicy
  env_wrapper: envs.PreviousRewardObservation
  callback:
    - sb3_secbad.ppo.callbacks.TrajectoryDetectionCallback:
        eval_freq: 50000
  latent_dim: 5
  decode_state: true
  normalize: "dict(norm_obs=False, norm_reward=True)"
  n_envs: 8
  learning_rate: !!float 1e-3
  n_steps: 256
  batch_size: 512
  n_epochs: 10
  gamma: 0.95
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5

# SeCBAD-PendulumGain-v0: budget 3e+05 steps, the PendulumMass entry's settings for every algorithm; the second custom-env example (envs.piecewise.pendulum_gain): the motor's polarity and strength jump, so the right torque flips with the context, which only the dynamics reveal.
SeCBAD-PendulumGain-v0:
  n_timesteps: !!float 3e5
  normalize_states: true
  policy: SeCBADPolicy
  env_wrapper: envs.PreviousRewardObservation
  callback:
    - sb3_secbad.ppo.callbacks.TrajectoryDetectionCallback:
        eval_freq: 50000
  latent_dim: 5
  decode_state: true
  normalize: "dict(norm_obs=False, norm_reward=True)"
  n_envs: 8
  learning_rate: !!float 1e-3
  n_steps: 256
  batch_size: 512
  n_epochs: 10
  gamma: 0.95
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
