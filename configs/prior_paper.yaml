# The paper-size prior: T = 128 textures and the widths of Kato and Harada (2019); for a GPU.
decoder:
  latent_size: 8
  grid_size: 17
  texture_size: 128
  texture_base: 4
  shape_widths: [1024, 2048]
  texture_widths: [256, 128, 64, 32, 16, 8]
  symmetric: true
  bound: 0.6
  base_half_size: [0.5, 0.2, 0.21]
image_size: 128
batch_models: 64
views_per_model: 3
learning_rate: 0.0001
max_steps: 100000
decay_steps: 0             # constant learning rate, as in the paper
final_learning_rate: 0.00001
silhouette_weight: 1.0
silhouette_scales: [1, 2, 4, 8]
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
free_latent_steps: 0        # > 0: the last steps train the decoder with a free latent per training car
latent_learning_rate: 0.01  # those latents' Adam (lazy: only the batch's rows move)
latent_match_weight: 1.0    # the encoder meanwhile learns to predict them (cosine distance)
