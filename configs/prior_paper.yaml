# The paper-size prior, for a GPU: T = 128 textures and the widths of Kato and Harada (2019).
# Only what differs from configs/prior_cpu.yaml, which documents every key.
decoder:
  texture_size: 128
  shape_widths: [1024, 2048]
  texture_widths: [256, 128, 64, 32, 16, 8]
image_size: 128
batch_models: 64
learning_rate: 0.0001
max_steps: 100000
decay_steps: 0             # constant learning rate, as in the paper
silhouette_scales: [1, 2, 4, 8]
free_latent_steps: 0       # no free-latent phase
