# DynaMITE-RL (Liang et al. 2024) on the same machinery: VariBAD's belief with its three changes
# (session-masked reconstruction, session prior, consistency) and its session-termination head;
# the PPO and belief-model settings of varibad_ppo.yml for every env (tests/test_zoo_fairness.py).

# SeCBAD-AntDir-v0: budget 1e+06 steps (the belief family's), CPU time not yet measured.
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
  # DynaMITE-RL's terms: the consistency hinge, and the session-termination head trained with the model
  consistency_weight: 1.0
  change_weight: 1.0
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

# SeCBAD-AntVel-v0: budget 1e+06 steps (the belief family's), CPU time not yet measured.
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
  # DynaMITE-RL's terms: the consistency hinge, and the session-termination head trained with the model
  consistency_weight: 1.0
  change_weight: 1.0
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

# SeCBAD-CheetahDir-v0: budget 1e+06 steps (the belief family's), CPU time not yet measured.
SeCBAD-CheetahDir-v0:
  n_timesteps: !!float 1e6
  policy: SeCBADPolicy
  env_wrapper: envs.PreviousRewardObservation
  callback:
    - sb3_secbad.ppo.callbacks.TrajectoryDetectionCallback:
        eval_freq: 50000
  latent_dim: 5
  # DynaMITE-RL's terms: the consistency hinge, and the session-termination head trained with the model
  consistency_weight: 1.0
  change_weight: 1.0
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

# SeCBAD-CheetahVel-v0: budget 1e+06 steps (the belief family's), CPU time not yet measured.
SeCBAD-CheetahVel-v0:
  n_timesteps: !!float 1e6
  policy: SeCBADPolicy
  env_wrapper: envs.PreviousRewardObservation
  callback:
    - sb3_secbad.ppo.callbacks.TrajectoryDetectionCallback:
        eval_freq: 50000
  latent_dim: 5
  # DynaMITE-RL's terms: the consistency hinge, and the session-termination head trained with the model
  consistency_weight: 1.0
  change_weight: 1.0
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

# SeCBAD-CheetahGoal-v0: budget 1e+06 steps (the belief family's), CPU time not yet measured.
SeCBAD-CheetahGoal-v0:
  n_timesteps: !!float 1e6
  policy: SeCBADPolicy
  env_wrapper: envs.PreviousRewardObservation
  callback:
    - sb3_secbad.ppo.callbacks.TrajectoryDetectionCallback:
        eval_freq: 50000
  latent_dim: 5
  # DynaMITE-RL's terms: the consistency hinge, and the session-termination head trained with the model
  consistency_weight: 1.0
  change_weight: 1.0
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

# SeCBAD-GridWorld-v0: budget 5e+05 steps (the belief family's), CPU time not yet measured.
SeCBAD-GridWorld-v0:
  n_timesteps: !!float 5e5
  policy: SeCBADPolicy
  env_wrapper: envs.PreviousRewardObservation
  callback:
    - sb3_secbad.ppo.callbacks.TrajectoryDetectionCallback:
        eval_freq: 50000
  latent_dim: 5
  # DynaMITE-RL's terms: the consistency hinge, and the session-termination head trained with the model
  consistency_weight: 1.0
  change_weight: 1.0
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

# SeCBAD-PointMaze-v0: budget 5e+05 steps (the belief family's), CPU time not yet measured.
SeCBAD-PointMaze-v0:
  n_timesteps: !!float 5e5
  policy: SeCBADPolicy
  env_wrapper: envs.PreviousRewardObservation
  callback:
    - sb3_secbad.ppo.callbacks.TrajectoryDetectionCallback:
        eval_freq: 50000
  latent_dim: 5
  # DynaMITE-RL's terms: the consistency hinge, and the session-termination head trained with the model
  consistency_weight: 1.0
  change_weight: 1.0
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

# SeCBAD-AntMaze-v0: budget 1e+06 steps (the belief family's), CPU time not yet measured.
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
  # DynaMITE-RL's terms: the consistency hinge, and the session-termination head trained with the model
  consistency_weight: 1.0
  change_weight: 1.0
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

# SeCBAD-RTC-v0: budget 1e+06 steps (the belief family's), CPU time not yet measured.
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
  # DynaMITE-RL's terms: the consistency hinge, and the session-termination head trained with the model
  consistency_weight: 1.0
  change_weight: 1.0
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

# SeCBAD-PendulumMass-v0: budget 3e+05 steps (the belief family's), CPU time not yet measured.
SeCBAD-PendulumMass-v0:
  n_timesteps: !!float 3e5
  normalize_states: true
  policy: SeCBADPolicy
  env_wrapper: envs.PreviousRewardObservation
  callback:
    - sb3_secbad.ppo.callbacks.TrajectoryDetectionCallback:
        eval_freq: 50000
  latent_dim: 5
  # DynaMITE-RL's terms: the consistency hinge, and the session-termination head trained with the model
  consistency_weight: 1.0
  change_weight: 1.0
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
  # DynaMITE-RL's terms: the consistency hinge, and the session-termination head trained with the model
  consistency_weight: 1.0
  change_weight: 1.0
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
