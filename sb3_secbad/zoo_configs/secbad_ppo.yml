# SeCBAD-PPO (paper §3): the paper's PPO settings with 4 epochs, the exact context posterior as the training
# segment source, the trajectory posterior at evaluation; why each setting: zoo_configs/README.md.

# SeCBAD-AntDir-v0: 1e6 steps, about 18 min on 2 cores; MuJoCo PPO settings shared by every algorithm; docs/results/antdir.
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
    # the codebook (not the paper's): the trajectory posterior scores each candidate exactly under the
    # decoder on 1,024 of the model's own settled beliefs, fitted when training ends; chosen on
    # test-free episodes and confirmed on 4 seeds (with the learned noise): docs/results/detection
    - sb3_secbad.ppo.callbacks.CodebookCallback:
        size: 1024
  # the trajectory posterior's test-time reading (not the paper's): the codebook's predictive 1.41 x
  # as wide as the decoder's noise, the MAP held until another start wins by 0.5 nats; chosen on
  # validation episodes, measured on test over 4 seeds: docs/results/detection
  noise_scale: 1.41
  hold_margin: 0.5
  # the trajectory posterior's prior: the Monte-Carlo hazard of effective segments (not the paper's);
  # chosen over the memoryless prior on validation episodes over 3 seeds: docs/results/detection
  trajectory_hazard: effective
  latent_dim: 10
  # heavy-tailed decoders (the belief family's AntDir setting, not the paper's): chosen over the
  # learned Gaussian noise on validation episodes over 3 seeds at one commit: docs/results/detection
  decoder_noise: student_t
  segment_source: context
  top_k: 32
  max_segment_length: 200
  hazard: env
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

# SeCBAD-AntVel-v0: budget 1e+06 steps, about 15 min on a 2-core CPU; the paper trains far longer (its curves run to 1e8 frames).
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
  segment_source: context
  top_k: 32
  max_segment_length: 200
  hazard: env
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

# SeCBAD-CheetahDir-v0: budget 1e+06 steps, about 11 min on a 2-core CPU (beside a varibad_ppo run); docs/results/cheetahdir_1M.
SeCBAD-CheetahDir-v0:
  n_timesteps: !!float 1e6
  policy: SeCBADPolicy
  env_wrapper: envs.PreviousRewardObservation
  callback:
    - sb3_secbad.ppo.callbacks.TrajectoryDetectionCallback:
        eval_freq: 50000
  latent_dim: 5
  segment_source: context
  top_k: 32
  max_segment_length: 200
  hazard: env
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

# SeCBAD-CheetahVel-v0: budget 1e+06 steps, 41 min measured beside other runs (vae_updates 32 and the change head; 7 min before); the paper's curves run to 1e8 frames.
SeCBAD-CheetahVel-v0:
  n_timesteps: !!float 1e6
  policy: SeCBADPolicy
  env_wrapper: envs.PreviousRewardObservation
  callback:
    - sb3_secbad.ppo.callbacks.TrajectoryDetectionCallback:
        eval_freq: 50000
  latent_dim: 5
  segment_source: context
  top_k: 32
  max_segment_length: 200
  hazard: env
  vae_updates: 32
  # the change head (not the paper's; DynaMITE-RL's session ends, per candidate): docs/results/detection
  change_head: true
  change_weight: 0.0
  change_updates: 16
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
  segment_source: context
  top_k: 32
  max_segment_length: 200
  hazard: env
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
  segment_source: context
  top_k: 32
  max_segment_length: 200
  hazard: env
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
  segment_source: context
  top_k: 32
  max_segment_length: 200
  hazard: env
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

# SeCBAD-AntMaze-v0: budget 1e+06 steps, about 15 min on a 2-core CPU (estimated from measured steps/s); goal cells of the U-maze move between segments.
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
  segment_source: context
  top_k: 32
  max_segment_length: 200
  hazard: env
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

# SeCBAD-RTC-v0: budget 1e+06 steps (56 h of simulated calls), 28 min measured on a 2-core CPU (two runs in parallel, one thread each; with the change head and 8 VAE updates); the paper trains in AlphaRTC, whose budget it does not state.
SeCBAD-RTC-v0:
  n_timesteps: !!float 1e6
  policy: SeCBADPolicy
  env_wrapper: envs.PreviousRewardObservation
  callback:
    - sb3_secbad.ppo.callbacks.TrajectoryDetectionCallback:
        eval_freq: 50000
  latent_dim: 5
  # heavy-tailed decoders fitted 8 times per rollout (the belief family's RTC settings, not the
  # paper's): chosen on validation episodes, every criterion of the detection goal met on 3 seeds
  # of the test episodes: docs/results/detection
  decoder_noise: student_t
  vae_updates: 8
  # the trajectory posterior's test-time reading (not the paper's): the MAP held until another start
  # wins by 0.5 nats (the Student-t decoder flickers between competing starts without it)
  hold_margin: 0.5
  segment_source: context
  top_k: 32
  max_segment_length: 200
  hazard: env
  # the change head (not the paper's; DynaMITE-RL's session ends, per candidate): docs/results/detection
  change_head: true
  change_weight: 0.0
  change_updates: 16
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

# SeCBAD-PendulumMass-v0: budget 3e+05 steps, about 3 min on a 2-core CPU (two runs at a time); the example env of docs/custom_envs.md, made with envs.PiecewiseContextWrapper: Pendulum's mass jumps between segments and only the dynamics reveal it (so the belief family decodes states).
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
  segment_source: context
  top_k: 32
  max_segment_length: 200
  hazard: env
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
  segment_source: context
  top_k: 32
  max_segment_length: 200
  hazard: env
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
