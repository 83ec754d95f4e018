# synth-kitti scenes for train-size (fit/cue_train_cli.py): dense like configs/synth_dense.yaml,
# and each car stretched or shrunk along its length, so that the cue learns to read a length
# over KITTI's range of cars (about 2.6-6 m here) rather than the generator's few body lengths.
# Only what differs from configs/synth_kitti.yaml.
scene:
  cars_per_frame: 11.0
  length_scale: [0.8, 1.25]
