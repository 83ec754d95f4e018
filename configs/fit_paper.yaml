# The paper's own settings (Beker et al. 2020, "Loss Functions", "Implementation Details"):
# only what differs from configs/fit.yaml, which documents every key.
ground_weight: 0.0            # no ground term
depth_init: mean              # every car starts at mu_z
shape_init_norm: 0.0          # the shape latent keeps its N(0, 0.01) draw
depth_calibration: none       # the depth map is used as it is
decay_fraction: 0.0           # a constant learning rate
hypothesis_mesh_step: 1       # hypotheses rendered with the full mesh
dimension_prior: l1           # the L1 pull to the mean dimensions ...
dimension_weight: 0.1         # ... at the paper's weight
hypotheses: [h, h+15, h-15, "-h", random]   # no front / back turn
hypothesis_depth_loss: absolute  # hypotheses scored with the fit's own L_d
heading_cue: none              # no heading cue
size_cue: none                 # every car starts at the mean size
mask_snap_px: 0                # the detector's masks as they are
hull_weight: 0.0               # the box need not hold the depth map's points of the car
steps: 150                     # 150 Adam iterations, every car all of them ...
stop_window: 0                 # ... (no per-car stop)
coarse_steps: 0                # every step at full resolution
hypothesis_settle: 0           # every car's hypotheses on every step
lifter: none                   # every car starts from the depth map
