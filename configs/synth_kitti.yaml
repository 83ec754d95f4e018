# synth-kitti settings: every field with its default. Pass with --config; a key that is not
# listed here is an error. --noise picks the preset these noise values override.
scene:
  cars_per_frame: 7.0        # Poisson mean of cars 5-60 m away
  min_distance: 5.0
  max_distance: 60.0
  parked_fraction: 0.5       # cars parked at the kerb; the rest drive in lanes
  random_yaw_fraction: 0.1   # cars at any yaw
  far_cars: 1.0              # Poisson mean of cars beyond max_distance (labelled DontCare)
  lanes_per_side: [1, 2]
  buildings: true
  length_scale: [1.0, 1.0]   # each car's length times a log-uniform factor in [low, high] (size-cue training)
noise:
  depth:                     # a monocular depth estimate (abs-rel about 0.09)
    scale_sigma: 0.07        # per-frame log-scale bias
    field_sigma: 0.1         # smooth relative error field
    field_cells: 6
    bleed_px: 3              # depth smeared across object edges
    far_metres: 60.0
    far_dropout: 0.5         # share of pixels beyond far_metres left invalid
    pixel_sigma: 0.02
    object_sigma: 0.0        # each object's own relative depth offset (needs the instance map)
    scale_bias: 0.0          # a further per-frame scale, uniform in 1 +- scale_bias
    hole_fraction: 0.0       # share of the image in 8 x 8 holes without depth
    sparse_fraction: 1.0     # < 1: only this random share of the pixels keeps depth (LiDAR-like)
  detector:                  # an instance segmenter
    mask_px: 2               # erosion / dilation
    mask_grid: 0             # > 0: masks drawn on this many cells across their box first (28: Mask R-CNN's head)
    mask_wobble_px: 0.0      # > 0: then each outline moved by a smooth random displacement of this sigma, pixels
    box_jitter: 0.03         # of the box size
    miss_occluded: 0.4       # chance to miss a largely occluded car
    false_positives: 0.5     # Poisson mean per frame
    score_noise: 0.08
