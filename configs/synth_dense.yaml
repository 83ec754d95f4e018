# synth-kitti scenes with more cars a frame: more training examples a rendered frame for
# train-heading (fit/commands/train_cues.py). Only what differs from configs/synth_kitti.yaml.
scene:
  cars_per_frame: 11.0
