# synth-kitti scenes for train-size (fit/commands/train_cues.py): dense like configs/synth_dense.yaml,
# and each car stretched or shrunk along its length, so that the cue learns to read a length
# from the pixels over a wider range than the generator's, instead of recalling its body types.
# Only what differs from configs/synth_kitti.yaml.
scene:
  cars_per_frame: 11.0
  length_scale: [0.8, 1.25]
