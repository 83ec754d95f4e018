# train-lifter's base config: every key at its default (fit.lifter.training.LifterTrainConfig),
# the bundled lifter's run (fit/lifter/weights/README.md). Other configs list only what they
# change; `train-lifter --set key=value` changes one key.
crop_size: 48                 # S: the square crop's side, pixels (a multiple of 16)
width: 16                     # the first convolution stage's channels (then 2x, 4x, 4x)
bins: 12                      # K: alpha's bins (front and back are different bins)
jitters: 2                    # crops a fitted car: the box as detected, then moved / scaled a little
weighting: confidence         # an example's weight: confidence (the fit's score_3d), none (1), filter
min_confidence: 0.3           # weighting filter: cars whose fit scored under this are left out
held_out_fraction: 0.1        # share of the frames held out, measured against their fits every eval_every
batch: 64                     # examples a step (all processes together), half of them mirrored
max_steps: 6000
learning_rate: 0.002          # AdamW
decay_steps: 3000             # a half cosine to final_learning_rate over the last decay_steps steps
final_learning_rate: 0.00001
weight_decay: 0.0001
angle_weight: 1.0             # weight of alpha's bin and residual losses beside the Gaussian NLL
seed: 0                       # the net's start, the held-out frames and every step's batch
log_every: 50
eval_every: 500
checkpoint_every: 250
