# fit-kitti's base config: every key at its default (fit.config.FitConfig), each documented
# once here. Other configs list only what they change; `fit-kitti --set key=value` changes one
# key. These are the settings the accuracy benchmark measures best on frames it was not tuned
# on (benchmarks/RESULTS.md). docs/method.md says what each choice beyond the paper does.

# --- optimiser: Adam over every car's variables, all cars of a frame together
steps: 100                    # Adam iterations per frame at most (a car stops sooner once it stands still: stop_window)
learning_rate: 0.03
decay_fraction: 0.5           # the last this fraction of the steps lowers the rate in a half cosine to final_learning_rate
final_learning_rate: 0.0      # (Adam's steps never shrink on their own: a constant rate ends the fit jittering)
betas: [0.5, 0.9]

# --- losses: total = sum of weight * term per car (fit/objective/losses.py); a weight of 0 turns a term off
pixel_weight: 1.0             # lambda_p, L_p: colour L1, the render composited over the observed crop
box_weight: 1.0               # lambda_b, L_b = max(1 - IoU(rendered box, detection box) - box_margin, 0)
mask_weight: 1.0              # lambda_m, L_m = 1 - soft IoU with the union of the frame's masks
depth_weight: 0.2             # lambda_d, L_d: depth L1 on foreground x rendered pixels
dimension_weight: 0.01        # lambda_dim, weight of the size prior L_dim
ground_weight: 5.0            # lambda_g, L_g: distance of the box bottom from the road (not in the paper)
hull_weight: 5.0              # L_hull (fit/objective/hull.py; not in the paper): mean distance of the car's mask pixels, lifted
                              # by the depth map, outside the box's footprint, times the map's trust at the car
dimension_prior: student      # gaussian: 0.5 sum(((d - mean) / std)^2), std_dims below; l1: the paper's L1 to mean_dims
                              # (metres), whose constant pull holds any size with weaker evidence at the mean;
                              # student: Student's t (2 dof) on the same standardised sizes, the Gaussian near
                              # the mean but with a pull that fades beyond 1.4 std, so a long car can stay long
depth_loss: absolute          # absolute: L_d compares metres; centred: each car's depth less its own centre (shape only);
                              # both: the mean of the two
depth_tilt_spread: 0.0        # road+contact: L_d lets s^2 / (s^2 + this^2) of the left-right tilt of a car's depth
                              # residual go unpaid, s how much the map's error changes along the road under the car
                              # (fit.evidence.road.band_spreads): where the map's error changes across a car, its tilt would
                              # turn the car. 0: every tilt counts (the default; docs/method.md, "Losses", says why)
box_margin: 0.1               # t_b

# --- crops and detections
crop_size: [64, 64]           # H_c, W_c: every car is rendered straight into its own crop
crop_margin: 0.15             # the crop is the detection box grown by this fraction per side
min_height: 20.0              # detections shorter than this (px) are dropped
border: 1.0                   # a box within this many px of an image edge is cut there (a truncated car): it is
                              # fitted, its cut edges, the pixels beyond the image and its road contact charged nothing
min_cut_extent: 0.0           # a cut box narrower across its cut than this share of its size along it is dropped
                              # (too little of the car in view; fit.evidence.inputs.cut_extent)
occluder_margin: 0.0          # > 0: pixels in a car's box, outside every mask, nearer than (1 - this) times the car's
                              # nearest surface hide it and count as its foreground, and a box edge that something
                              # nearer ends (another mask or such pixels) is not charged for a render beyond it
                              # (fit/evidence/occluders.py); 0: off
min_score: 0.0                # detections scored under this are dropped before fitting (fit-kitti --min-score);
                              # 0.3 or 0.5 fit fewer cars and move 3D AP40 by under a point (RESULTS)
mask_snap_px: 3               # each mask is grown or shrunk by up to this many px to where the image's colour steps
                              # most across its outline (fit/evidence/mask_edges.py), before the size cue, the road contact
                              # and the mask loss read it; 0 keeps the detector's masks as they are

# --- priors of the parameterisation (KITTI train cars)
mean_depth: 28.01             # mu_z, metres
std_depth: 16.32              # sigma_z
mean_dims: [1.53, 1.63, 3.88] # h, w, l metres
std_dims: [0.14, 0.10, 0.43]

# --- start
depth_init: median            # mean: the paper's mu_z; median: the depth map inside the mask + depth_init_offset
depth_init_offset: 1.0        # metres from the visible surface to the box's bottom centre (median start)
yaw_init_std: 0.1             # h_sin, h_cos ~ N(0, yaw_init_std)
latent_init_std: 0.01         # shape and texture latents ~ N(0, latent_init_std), projected onto the sphere
shape_init_norm: 1.0          # > 0: the shape latent starts at this norm (same direction); 0 keeps the draw
texture_init_norm: 0.0        # the same for the texture latent

# --- rotation hypotheses, tried on the steps named below; the best sets each car's angle
hypotheses: [h, h+15, h-15, "-h", random, h+180]   # h+180: the front / back turn (the paper has the first five)
scorer: loss                  # loss (the fitting loss itself), image (L_p + L_m + L_b only) or ssim
turn_scorer: loss             # loss: as scorer; image: a car turns round (> 90 deg) only if L_p + L_m + L_b prefer it
hypothesis_depth_loss: both   # the L_d the hypotheses are scored with (values as depth_loss): both keeps the
                              # car's depth profile where the map is off at the car by an offset
hypothesis_scale: 0.5         # hypotheses are scored on the crops at this fraction of crop_size (1: full)
hypothesis_warmup: 0          # every step below this one tries the hypotheses ...
hypothesis_every: 1           # ... and after it every this-many-th step (0: none after the warm-up)
hypothesis_mesh_step: 2       # hypotheses are rendered with every this-many-th grid line of the decoder's mesh
coarse_steps: 50              # the first this-many steps render each car at hypothesis_scale with the hypotheses' mesh
                              # (a quarter of the pixels and faces): the early steps move cars by metres, the fine
                              # crops matter only once they are near
hypothesis_settle: 5          # > 0: a car whose last this-many scorings in a row kept its heading (the winner within
                              # 20 deg of its angle, front / back margin >= hypothesis_settle_margin) is settled: its
                              # hypotheses are scored only every hypothesis_settled_every-th step, as a check that opens
                              # it again when it fails (0: every car on every scoring step)
hypothesis_settle_margin: 0.01
hypothesis_settled_every: 5
# --- per-car stop (not in the paper): a car whose box and loss have stopped moving takes no more
#     steps (the batch shrinks to the cars still moving; steps stays the upper bound)
stop_window: 10               # > 0: stop a car once its box stayed this many steps within stop_move metres (centre and
                              # each dimension) and stop_turn degrees, and its loss within stop_loss (relative), of now
stop_move: 0.02
stop_turn: 0.5
stop_loss: 0.002
                              # (1, or a step that does not divide the decoder's grid_size - 1: the full mesh)

# --- road and depth map
depth_calibration: road+contact  # none; road: divide each car's depth by the map's error on the road below it;
                              # road+contact: then blend with the depth the car's mask gives on the road plane
                              # (its bottom row; its top and bottom rows with the size cue's height), each by
                              # its reliability. A map known to be exact at the cars (LiDAR): road
contact_map_sigma: 0.01       # road+contact: the map's relative error at a car that its band cannot see
contact_edge_px: 1.5          # road+contact: the mask's edge error, pixels
ground_sigma: stated          # road+contact: stated: the mask's depth errs by contact_edge_px and the size cue's height
                              # error; checked: grown where its contact and silhouette depths disagree beyond those,
                              # as a mask drawn too big or too small makes them (fit.evidence.road.ground_depths; measured,
                              # not the default: docs/method.md says why)
camera_height: 1.65           # metres above the road (KITTI's rig)
road_plane: level             # level: camera_height straight down; fitted: a plane fitted to the near road
ranging_share: 0.3            # a depth map valid on less than this share of the image's lower 45 % is a ranging
                              # sensor's (a LiDAR scan), metric where it has points: a car is calibrated only where the
                              # map's road band agrees with the road model within ranging_tolerance, else its depth is
                              # taken as measured; frames/<id>.json's "road" says so. 0: every map is an estimate
ranging_tolerance: 0.03       # relative: a ranging map's road band off the road plane by more than this shows the plane wrong
ranging_min_tilt: 1.0         # degrees: a ranging map's road is the plane fitted to it when that tilts at least this much
                              # (real roads: 1-3.6 deg in ../shared/kitti_sample), else level (level synthetic roads fit
                              # to 0-0.9 deg from stray points)
hull_trust_sigma: 0.005       # L_hull's trust of a car: exp(-e^2 / (2 this^2)), e the map's relative error on the road
                              # under it (offset and change along the road, fit.evidence.road): exact and LiDAR maps read ~0
hull_cap: 1.5                 # metres: a point further outside the box pulls no more (bleeding edges, other objects)
hull_scatter_margin: 1.0      # a point pulls only by how far it lies outside the box beyond this many sigmas of the
                              # map's scatter from pixel to pixel on the road beside the car, times its range
                              # (fit.evidence.road.band_scatters): 0 for an exact map; per-point noise otherwise stretches boxes

# --- size cue (fit/cues/size.py; not in the paper): each car's length starts at what a small net
#     reads from its mask and depth, not at mean_dims' length; the fit's terms move it from there
size_cue: bundled             # bundled: fit/cues/weights/size_cue.safetensors; none: start at the mean; or a train-size .safetensors

# --- heading cue (fit/cues/heading.py; not in the paper): a car turns round after the fit when
#     log(p / (1 - p)) > heading_cue_threshold + heading_cue_margin_weight * heading_margin,
#     p the cue's chance that it faces the other way
heading_cue: bundled          # bundled: fit/cues/weights/heading_cue.safetensors; none: off; or a train-heading .safetensors
heading_cue_threshold: 0.0    # log-odds: 0 turns a car whenever the cue finds the other way more likely
heading_cue_margin_weight: 0.0  # > 0: a car the fit's own hypotheses told apart clearly needs a surer cue

# --- lifter (fit/lifter/; not in the paper): each car starts at the box a small net, trained on
#     fit-kitti's own boxes (train-lifter), gives at once: offset, depth, size and heading; the fit
#     (its hypotheses included) goes on from there
lifter: bundled               # none: the depth-map start; bundled: fit/lifter/weights/lifter.safetensors; or a train-lifter .safetensors

# --- shapes, confidence, renderer, randomness
shapes: optimise              # optimise; random: frozen random latents; cuboid: the undeformed box
confidence: full              # full, silhouette, protrusion or none (fit/objective/confidence.py)
confidence_mask: 0.1          # alpha_m
confidence_protrusion: 0.03   # alpha_b
sigma: 0.5                    # silhouette softness, pixels of the crop
seed: 0                       # each car's seed derives from this, the frame id and the car's detection index
