# train-prior's base config: every key at its default (prior.train.TrainConfig), the CPU-size
# prior of the bundled weights: T = 16 textures, small widths; 6000 steps through the encoder at
# a constant rate, then 2500 with free latents while the rate decays (prior/weights/README.md).
# Other configs list only what they change; `train-prior --set key=value` changes one key.
decoder:
  latent_size: 8
  grid_size: 17
  texture_size: 16
  texture_base: 4
  shape_widths: [256, 512]
  texture_widths: [32, 16, 8]
  symmetric: true
  bound: 0.6
  base_half_size: [0.5, 0.2, 0.21]
image_size: 64
batch_models: 16
views_per_model: 3
learning_rate: 0.0003
max_steps: 8500
decay_steps: 2500          # a half cosine to final_learning_rate over the last 2500 steps
final_learning_rate: 0.00001
silhouette_weight: 1.0
silhouette_scales: [1, 4]
colour_weight: 1.0
smoothness_weight: 0.05
normal_weight: 0.3
sphere_weight: 0.05
sphere_samples: 64
held_out_fraction: 0.1
split_seed: 0
seed: 0
log_every: 20
eval_every: 500
eval_models: 48
checkpoint_every: 200
sigma: 0.5
free_latent_steps: 2500     # the last 2500 steps train the decoder with a free latent per training car
latent_learning_rate: 0.01  # those latents' Adam (lazy: only the batch's rows move)
latent_match_weight: 1.0    # the encoder meanwhile learns to predict them (cosine distance)
