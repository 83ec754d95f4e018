# The paper's own settings (Beker et al. 2020, "Loss Functions", "Implementation Details"):
# only what differs from configs/fit.yaml, which documents every key.
ground_weight: 0.0            # no ground term
depth_init: mean              # every car starts at mu_z
shape_init_norm: 0.0          # the shape latent keeps its N(0, 0.01) draw
depth_calibration: none       # the depth map is used as it is
decay_fraction: 0.0           # a constant learning rate
hypothesis_mesh_step: 1       # hypotheses rendered with the full mesh
