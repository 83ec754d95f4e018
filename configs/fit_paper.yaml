# fit-kitti settings: the paper's values (Beker et al. 2020, "Loss Functions", "Implementation
# Details"), with METHOD.md's settled choices. Every key is listed; unknown keys are errors.
steps: 150                    # Adam iterations per frame (all cars of a frame together)
learning_rate: 0.03
betas: [0.5, 0.9]
pixel_weight: 1.0             # lambda_p, L_p colour L1 (render composited over the observed crop)
box_weight: 1.0               # lambda_b, L_b = max(1 - IoU - box_margin, 0)
mask_weight: 1.0              # lambda_m, L_m = 1 - IoU with the union of the frame's masks
depth_weight: 0.2             # lambda_d, L_d depth L1 on foreground x rendered pixels
dimension_weight: 0.1         # lambda_dim, weight of the size prior L_dim
dimension_prior: l1           # l1: the paper's L1 to the mean dimensions (metres); gaussian: 0.5 sum(((d - mean) / std)^2)
ground_weight: 0.0            # lambda_g, L_g: distance of the box bottom from the road plane (not in the paper: 0)
box_margin: 0.1               # t_b
crop_size: [64, 64]           # H_c, W_c: every car is rendered straight into its own crop
crop_margin: 0.15             # the crop is the detection box grown by this fraction per side
min_height: 20.0              # detections shorter than this (px) are dropped
border: 1.0                   # detections within this many px of the image border are dropped
mean_depth: 28.01             # mu_z, KITTI train cars
std_depth: 16.32              # sigma_z
mean_dims: [1.53, 1.63, 3.88] # h, w, l metres
std_dims: [0.14, 0.10, 0.43]
depth_init: mean              # mean: the paper's mu_z; median: depth map inside the mask + offset
depth_init_offset: 1.0        # metres from the visible surface to the box's bottom centre (median init)
depth_calibration: none       # none (the paper); road: divide each car's depth by the map's error on the road below it
camera_height: 1.65           # metres above the road (KITTI's rig), for depth_calibration: road
road_plane: level             # level: camera_height straight down; fitted: the normal fitted to the near road (fit/road.py)
yaw_init_std: 0.1             # h_sin, h_cos ~ N(0, 0.1)
latent_init_std: 0.01         # shape and texture latents ~ N(0, 0.01), projected onto the sphere
shape_init_norm: 0.0          # 0: keep the draw (the paper); > 0: the shape latent starts at this norm (fit/fitter.py)
texture_init_norm: 0.0        # the same for the texture latent (0: the draw as it is; 1 measured no better, RESULTS.md)
hypotheses: [h, h+15, h-15, "-h", random]   # add h+180 for the front / back ambiguity
scorer: loss                  # loss (the fitting loss itself), image (L_p + L_m + L_b only) or ssim
hypothesis_scale: 0.5         # hypotheses are scored on the crops at this fraction of crop_size (1: full)
shapes: optimise              # optimise, random (frozen random latents) or cuboid
confidence: full              # full, silhouette, protrusion or none
confidence_mask: 0.1          # alpha_m
confidence_protrusion: 0.03   # alpha_b
sigma: 0.5                    # silhouette softness, pixels of the crop
seed: 0                       # per-frame seeds derive from this and the frame id
